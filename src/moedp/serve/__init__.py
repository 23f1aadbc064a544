"""`moedp serve`: a trained policy behind a WebSocket, for a robot (see docs/robot.md).

The client (`moedp.serve.client.PolicyClient`) needs only numpy, msgpack and websockets.
"""
