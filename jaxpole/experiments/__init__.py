"""The paper's study as code: scenario, stages, figures and report (`jaxpole study`)."""

from jaxpole.experiments.study import StudyConfig, run_study

__all__ = ["StudyConfig", "run_study"]
