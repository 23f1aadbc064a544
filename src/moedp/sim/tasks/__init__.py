"""One module per task. Every module here is imported by `moedp.sim.registry`; a task
class decorated with `@register` becomes available under its ``name``."""
