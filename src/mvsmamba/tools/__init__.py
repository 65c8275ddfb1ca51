"""Command-line tools: the speed benchmark (bench), the efficiency profile (profile), the memory soak (soak), the
ablation report (report), fusion of one folder (fuse), the pretrained export (export_pretrained) and the BatchNorm
statistics check (batchnorm); each runs as ``python -m mvsmamba.tools.<name>``."""
