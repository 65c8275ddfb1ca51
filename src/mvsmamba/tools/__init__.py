"""Command-line tools: the speed benchmark (bench), the efficiency profile (profile), the memory soak (soak) and
the ablation report (report); each runs as ``python -m mvsmamba.tools.<name>``."""
