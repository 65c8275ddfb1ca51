"""The command lines, each a console script ``mvsmamba-<name>`` (pyproject.toml's ``[project.scripts]``) that also
runs as ``python -m mvsmamba.tools.<module>``: the speed benchmark (bench), the efficiency profile (profile), the
memory soak (soak), the ablation report (report), fusion of one folder (fuse), the DTU and Tanks-and-Temples
evaluations (dtu, tanks), the checkpoint converter and inspector (checkpoints), the pretrained export
(export_pretrained), the BatchNorm statistics check (batchnorm), the confidence comparison (confidence), the stereo
baseline (stereo_baseline), the one-shot device check (gpu_check), the CPU-kernel build (build_cpu_kernel) and the
Triton compile check (compile_triton).

Their ``--help`` starts without torch: what a command runs is imported once its arguments are parsed, and the
measurements of the heaviest live beside them (timing for bench, profiling for profile, memory_soak for soak,
device_checks for gpu_check).
"""
