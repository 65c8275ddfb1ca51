"""Overrides that keep a test's evaluation quiet and in one process: no loader workers, progress bars or printed
config."""

QUIET_EVAL = ["data.num_workers=0", "~callbacks.rich_progress_bar", "trainer.enable_progress_bar=false",
              "extras.print_config=false"]
