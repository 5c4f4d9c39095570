"""The paper's study as code: scenario, stages, figures and report (`jaxpole study`)."""

from jaxpole.experiments.study import BUDGETS, StudyConfig, run_study

__all__ = ["BUDGETS", "StudyConfig", "run_study"]
