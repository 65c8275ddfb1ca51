"""The Lightning side: the LightningModule, callbacks, loggers, the checkpoint writer and the entry points' tasks."""
