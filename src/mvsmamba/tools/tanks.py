"""Tanks-and-Temples training-scene F-score by the official protocol (:mod:`mvsmamba.evaluation.tanks`):
``mvsmamba-tanks --pred Barn.ply --gt-dir trainingdata --scene Barn [--traj Barn.log]``."""
from __future__ import annotations

import argparse
from collections.abc import Sequence

__all__ = ["cli", "main"]

#: the training scenes with a tau of the toolbox's (mvsmamba.evaluation.tanks.TAU, which imports SciPy)
SCENES = ("Barn", "Caterpillar", "Church", "Courthouse", "Ignatius", "Meetingroom", "Truck")


def main(argv: Sequence[str] | None = None) -> dict:
    """Evaluate one scene and print its figures; returns :func:`~mvsmamba.evaluation.tanks.evaluate_scene`'s dict.
    Bad input exits with a one-line ``error: ...`` (status 1)."""
    parser = argparse.ArgumentParser(prog="mvsmamba-tanks",
                                     description="Tanks-and-Temples training-scene F-score (official protocol)")
    parser.add_argument("--pred", required=True, help="the fused PLY of the scene")
    parser.add_argument("--gt-dir", required=True, help="folder with {scene}.ply, {scene}.json, {scene}_trans.txt "
                        "(and {scene}_COLMAP_SfM.log with --traj), directly or in {scene}/")
    parser.add_argument("--scene", required=True, help=f"one of {', '.join(SCENES)} (another needs --tau)")
    parser.add_argument("--tau", type=float, default=None, help="distance threshold (default: the scene's)")
    parser.add_argument("--traj", default=None, help="the .log of the cameras the cloud was made with, when "
                        "they are not the reference's (the toolbox's trajectory alignment)")
    parser.add_argument("--no-icp", action="store_true", help="skip the ICP refinement of the alignment")
    args = parser.parse_args(argv)
    # start-up time: --help runs without SciPy, torch and OpenCV
    from mvsmamba.data.io import MVSDataError
    from mvsmamba.evaluation.tanks import evaluate_scene

    try:
        result = evaluate_scene(args.pred, args.gt_dir, args.scene, args.tau, icp=not args.no_icp,
                                trajectory=args.traj)
    except (MVSDataError, OSError) as err:
        raise SystemExit(f"error: {err}") from None
    print(f"{args.scene}: tau {result['tau']} precision {result['precision']:.2f} % recall {result['recall']:.2f} % "
          f"F-score {result['fscore']:.2f} % (fusion: {result['fusion']})")
    return result


def cli() -> int:
    """The console script ``mvsmamba-tanks``: :func:`main` on the command line, exit status 0 once the figures are
    printed."""
    main()
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
