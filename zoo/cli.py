"""``python -m sb3_rmarl.zoo <command>`` (also the ``sb3-rmarl-zoo`` console script).

Commands: ``train``, ``enjoy``, ``evaluate``, ``plot``, ``reproduce``, ``robustness``. A bad input (unknown
algo, env, key, experiment) ends with a one-line error and exit status 2.
"""

from __future__ import annotations

import argparse
import sys

import torch

from sb3_rmarl.zoo import enjoy, evaluate, plot, reproduce, robustness_matrix, train

COMMANDS = {
    "train": (train.add_arguments, train.train, "train an algorithm into logs/<algo>/<env>_<N>/"),
    "enjoy": (enjoy.add_arguments, enjoy.enjoy, "play a trained model (optionally attacked), record a GIF"),
    "evaluate": (evaluate.add_arguments, evaluate.evaluate, "robustness matrix of trained models"),
    "plot": (plot.add_arguments, plot.plot, "learning curves or robustness bars as PNG"),
    "reproduce": (reproduce.add_arguments, reproduce.reproduce, "the paper's Tables II-IV and Figure 2, resumable"),
    "robustness": (
        robustness_matrix.add_arguments,
        robustness_matrix.robustness,
        "robustness matrix under attacks the models never saw (seeds, CIs, worst case), resumable",
    ),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_rmarl.zoo", description=__doc__)
    subparsers = parser.add_subparsers(dest="command", required=True)
    for name, (add_arguments, _, help_text) in COMMANDS.items():
        subparser = subparsers.add_parser(name, help=help_text)
        add_arguments(subparser)
        subparser.add_argument(
            "--threads",
            type=int,
            default=1,
            help="torch threads (1 per job when jobs run in parallel; 2 can be faster for one run on an idle machine)",
        )
    args = parser.parse_args(argv)
    # Per-agent networks of 64 units are far too small for intra-op threads to pay; on a busy machine
    # extra threads even stall every op while they wait for a core.
    torch.set_num_threads(max(args.threads, 1))
    try:
        COMMANDS[args.command][1](args)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
