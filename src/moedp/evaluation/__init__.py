"""Closed-loop evaluation in simulation: conditions, the episode loop, env workers.

    from moedp.evaluation import evaluate_run
    result, out = evaluate_run("runs/tc_moe", episodes=20, conditions="both")   # what `moedp eval` runs
    result.summary["nominal"]["success_rate"]

`evaluate(policy, task, ...)` rolls out a policy object; errors are MoedpError subclasses
(EvalError, ConditionError, RunFolderError, CheckpointError). Names are loaded on first use.
"""

from moedp.lazy_exports import lazy_exports

_MODULE_OF = {
    "EvalError": "loop",
    "EvalResult": "loop",
    "evaluate": "loop",
    "evaluate_run": "loop",
    "ConditionError": "conditions",
    "NOMINAL": "conditions",
}

__all__ = sorted(_MODULE_OF)


__getattr__, __dir__ = lazy_exports(__name__, _MODULE_OF, globals())
