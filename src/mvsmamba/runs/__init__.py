"""What made a run: the experiment's identity (:mod:`.identity`) and the record every run writes and every
checkpoint carries (:mod:`.record`)."""
from mvsmamba.runs.identity import NOT_THE_EXPERIMENT, differences, experiment_config, fingerprint
from mvsmamba.runs.record import environment, job_identity, launch_mode, run_record

__all__ = ["NOT_THE_EXPERIMENT", "differences", "environment", "experiment_config", "fingerprint", "job_identity",
           "launch_mode", "run_record"]
