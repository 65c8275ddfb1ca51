"""``mvsmamba-build-cpu-kernel``: build the C++ CPU kernel (:mod:`mvsmamba.ssm.cpu_kernel`) into its cache ahead of
time and say which instruction set its vector path uses."""
from __future__ import annotations

import argparse
import os

WIDTHS = {16: "AVX-512 (16 channels per vector)", 8: "AVX2 + FMA (8 channels per vector)",
          0: "no vector path (plain C++ loops)"}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mvsmamba-build-cpu-kernel",
                                     description="Build the C++ CPU kernel into its cache ahead of time and say "
                                                 "which instruction set its vector path uses.",
                                     epilog="Environment: MVSMAMBA_KERNEL_CACHE (cache folder), "
                                            "MVSMAMBA_KERNEL_FLAGS (extra compiler flags), CXX (compiler).")
    parser.add_argument("--rebuild", action="store_true", help="compile again even if a verified build is cached")
    parser.add_argument("--where", action="store_true", help="print the library's path for this machine and exit")
    args = parser.parse_args(argv)
    from mvsmamba.ssm import cpu_kernel  # start-up time: --help runs without torch

    if args.where:
        print(cpu_kernel.library_path())
        return 0
    os.environ.pop("MVSMAMBA_CPU_KERNEL", None)  # building is what was asked for
    try:
        path = cpu_kernel.build(force=args.rebuild)
    except RuntimeError as error:
        print(f"error: the CPU kernel cannot be built: {error}")
        return 1
    print(f"{path}\nvector path: {WIDTHS.get(cpu_kernel.lanes_width(), '?')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
