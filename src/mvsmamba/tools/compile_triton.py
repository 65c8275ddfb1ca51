"""The Triton programs checked without a GPU: ``mvsmamba-compile-triton [--arch 90]`` compiles
every program, in float32 and float64 and with the options on and off, for a CUDA architecture (Triton's bundled
ptxas; no device needed) and prints each one's registers and spills. A program that does not compile is an error
(exit status 1), found before a GPU session spends minutes.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

#: the constexpr settings compiled: the network's (N = 16) tiles with every option on, and a small tile with none
_VARIANTS = {
    "chunk_ends": [dict(T=16, ROWS=64, BLOCK_N=16, HAS_BIAS=True, SOFTPLUS=True),
                   dict(T=16, ROWS=64, BLOCK_N=4, HAS_BIAS=False, SOFTPLUS=False)],
    "carry": [dict(CHANNELS=64, BLOCK_N=16)],
    "chunk_outputs": [dict(T=16, ROWS=64, BLOCK_N=16, HAS_D=True, HAS_Z=True, HAS_BIAS=True, SOFTPLUS=True),
                      dict(T=16, ROWS=64, BLOCK_N=4, HAS_D=False, HAS_Z=False, HAS_BIAS=False, SOFTPLUS=False)],
    "chunk_adjoints": [dict(T=16, ROWS=64, BLOCK_N=16, HAS_Z=True, HAS_BIAS=True, SOFTPLUS=True),
                       dict(T=16, ROWS=64, BLOCK_N=4, HAS_Z=False, HAS_BIAS=False, SOFTPLUS=False)],
    "carry_back": [dict(CHANNELS=64, BLOCK_N=16, HAS_GRAD_LAST=True),
                   dict(CHANNELS=64, BLOCK_N=16, HAS_GRAD_LAST=False)],
    "chunk_grads": [dict(T=16, ROWS=16, BLOCK_N=16, HAS_D=True, HAS_Z=True, HAS_BIAS=True, SOFTPLUS=True,
                         ONE_GROUP=True),
                    dict(T=16, ROWS=16, BLOCK_N=4, HAS_D=False, HAS_Z=False, HAS_BIAS=False, SOFTPLUS=False,
                         ONE_GROUP=False)],
}


def _ptxas_report(ptxas: Path, ptx: str) -> str:
    """ptxas' registers and spills of one program, for the architecture its PTX targets."""
    target = next(line.split()[1] for line in ptx.splitlines() if line.startswith(".target"))
    with tempfile.NamedTemporaryFile("w", suffix=".ptx", delete=False) as source:
        source.write(ptx)
    try:
        done = subprocess.run([str(ptxas), "-v", f"--gpu-name={target.rstrip(',')}", source.name, "-o", os.devnull],
                              capture_output=True, text=True)
    finally:
        os.unlink(source.name)
    lines = [line.split(":", 1)[-1].strip() for line in done.stderr.splitlines()
             if "registers" in line or "spill" in line]
    return "; ".join(lines) or done.stderr.strip()[-200:]


def compile_all(arch: int = 90) -> list[str]:
    """Compile every variant for sm_<arch>; the report lines. Raises on the first program that does not compile."""
    if os.environ.get("TRITON_INTERPRET", "0") not in ("", "0"):
        raise RuntimeError("unset TRITON_INTERPRET: the interpreter compiles nothing")
    # start-up time: --help runs without Triton and torch
    import triton
    from triton.backends.compiler import GPUTarget
    from triton.compiler import ASTSource

    from mvsmamba.ssm.triton_kernel import kernels  # the compiled (not interpreted) programs, imported directly

    ptxas = Path(triton.__file__).parent / "backends" / "nvidia" / "bin" / "ptxas"
    report = []
    for dtype in ("fp32", "fp64"):
        for name, variants in _VARIANTS.items():
            program = getattr(kernels, name)
            for constexprs in variants:
                signature = {arg: ("constexpr" if arg in constexprs else f"*{dtype}" if arg.endswith("_ptr") else "i32")
                             for arg in program.arg_names}
                source = ASTSource(fn=program, signature=signature,
                                   constexprs={(program.arg_names.index(k),): v for k, v in constexprs.items()})
                compiled = triton.compile(source, target=GPUTarget("cuda", arch, 32))
                usage = _ptxas_report(ptxas, compiled.asm["ptx"]) if ptxas.exists() else "no ptxas"
                report.append(f"{dtype} {name} {constexprs}: {usage}")
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mvsmamba-compile-triton",
                                     description="Compile every Triton program of the scan for a CUDA architecture, "
                                                 "without a GPU, and print registers and spills.")
    parser.add_argument("--arch", type=int, default=90, help="CUDA compute capability x 10 (default 90: H100)")
    args = parser.parse_args(argv)
    try:
        for line in compile_all(args.arch):
            print(line)
    except Exception as error:  # noqa: BLE001 - a compile error of any kind is the answer
        print(f"error: {type(error).__name__}: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
