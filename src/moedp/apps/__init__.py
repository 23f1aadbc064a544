"""Whole programs on top of the library, each behind one command.

demo.py       `moedp demo`: the bundled DP and MoE-DP (or your runs) side by side
selfcheck.py  `moedp selfcheck`: a small DP and MoE-DP trained on a synthetic problem
"""
