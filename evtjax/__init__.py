"""evtjax: how often do the Extended Voting Theorems and the modified ZMTEP hold?

The Python API (evtjax.api) is importable from here: `evtjax.load_object`, `evtjax.push`,
`evtjax.estimate_com`, `evtjax.run_study`, ... It is imported on first use, so `import evtjax`
(and the command line's `--help`) loads neither JAX, MuJoCo nor matplotlib.
"""

__version__ = "0.1.0"

# The names of evtjax.api, looked up there on first use (PEP 562).
_API = (
    "Calibration",
    "Estimate",
    "Push",
    "PushBatch",
    "StudyRun",
    "Translation",
    "TranslationPlan",
    "add_object",
    "calibrate",
    "estimate_com",
    "load_object",
    "load_results",
    "plan_translation",
    "push",
    "push_batch",
    "replay_metrics",
    "run_study",
    "translate",
)
__all__ = ["__version__", *_API]


def __getattr__(name: str):
    # Only the API's names: any other (a submodule not yet imported) must raise AttributeError
    # so that `from evtjax import region` falls back to importing the submodule.
    if name in _API:
        from evtjax import api

        return getattr(api, name)
    raise AttributeError(f"module 'evtjax' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
