"""Monte-Carlo studies: TOML definition (:mod:`.study`), Parquet parts / resume / merge
(:mod:`.storage`), summary statistics with binomial intervals (:mod:`.summary`), plots
(:mod:`.plots`) and the driver (:mod:`.driver`).  The batch engine is :mod:`eabs_jax.batch`."""
from studies.montecarlo.driver import RunOptions, RunReport, finalize, merge_study, run_study
from studies.montecarlo.study import Study, load_study, parse_study
from studies.montecarlo.summary import summarize

__all__ = ["RunOptions", "RunReport", "Study", "finalize", "load_study", "merge_study",
           "parse_study", "run_study", "summarize"]
