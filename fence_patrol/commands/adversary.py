"""``fence-patrol adversary``: learned attackers vs exact best responses, fictitious self-play,
and (in the RLlib venv) RLlib's multi-agent trainer."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

from fence_patrol.argtypes import int_at_least
from fence_patrol.commands.common import CliError, check_out_folder

HELP = "exploitability report: learned attackers vs exact best responses, self-play"
DESCRIPTION = ("Trains intruder agents (full and blind view) against fixed patrols (sweep, "
               "FindP, optimised, learned) and measures them next to the exact best "
               "response; trains a patrol by fictitious self-play against best-response "
               "oracles; writes exploitability.json, report.md, report.html and figures into "
               "--out. With --rllib GAME it runs RLlib PPO instead (needs the RLlib venv, "
               "make test-rllib).")

_positive_int = int_at_least(1)
_non_negative_int = int_at_least(0)


def _choices(allowed: tuple[str, ...], flag: str) -> Callable[[str], tuple[str, ...]]:
    def parse(text: str) -> tuple[str, ...]:
        items = tuple(x for x in text.split(",") if x)
        bad = [x for x in items if x not in allowed]
        if not items or bad:
            raise argparse.ArgumentTypeError(f"must be a comma-separated list of {allowed}, "
                                             f"got {text!r}")
        return items
    parse.__name__ = flag
    return parse


def _trainer(text: str) -> str:
    """``--trainer``: an attacker trainer; a removed one is refused with where it still is."""
    from agents.training.attacker import check_trainer
    from analytic.errors import ParameterError

    try:
        return check_trainer(text.strip())
    except ParameterError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fence-patrol adversary``."""
    from agents.training.attacker import ATTACKER_TRAINERS, AttackerConfig
    from fence_patrol.reports.exploitability import FENCES, PATROLS, VIEWS

    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--fences", type=_choices(tuple(FENCES), "fences"),
                        default=tuple(FENCES),
                        help=f"comma-separated, of {tuple(FENCES)} (default: {','.join(FENCES)})")
    parser.add_argument("--patrols", type=_choices(PATROLS, "patrols"), default=PATROLS,
                        help=f"comma-separated, of {PATROLS} (default: {','.join(PATROLS)})")
    parser.add_argument("--views", type=_choices(VIEWS, "views"), default=VIEWS,
                        help=f"comma-separated, of {VIEWS} (default: {','.join(VIEWS)})")
    parser.add_argument("--updates", type=_positive_int, default=40,
                        help="PPO updates per attacker (default: %(default)s)")
    parser.add_argument("--trainer", type=_trainer, default=AttackerConfig.trainer,
                        metavar="{" + ",".join(ATTACKER_TRAINERS) + "}",
                        help="the attacker's PPO, sb3-contrib's MaskablePPO (the only one; the "
                             "flag is kept for command lines of earlier versions, whose "
                             "'handwritten' was removed) (default: %(default)s)")
    parser.add_argument("--rounds", type=_positive_int, default=14,
                        help="fictitious self-play rounds (default: %(default)s)")
    parser.add_argument("--mc-fences", type=_positive_int, default=256,
                        help="fences per Monte Carlo estimate (default: %(default)s)")
    parser.add_argument("--mc-steps", type=_positive_int, default=600,
                        help="steps per Monte Carlo estimate (default: %(default)s)")
    parser.add_argument("--seed", type=_non_negative_int, default=0,
                        help="seed (default: %(default)s)")
    parser.add_argument("--rllib", choices=("two_sided", "robots"), default=None,
                        help="run RLlib PPO on this game instead (RLlib venv only)")
    parser.add_argument("--iterations", type=_positive_int, default=3,
                        help="RLlib training iterations (default: %(default)s)")


def run(args: argparse.Namespace) -> int:
    """Run the experiment (or RLlib); print the headline numbers."""
    check_out_folder(args.out)  # before the training, naming the flag
    from agents.runs import MAX_MONTE_CARLO_STEPS
    from agents.training.patrol import LIMITS

    for flag, name in (("--mc-fences", "mc_fences"), ("--mc-steps", "mc_steps")):
        high = LIMITS[name][1]  # train.py's bounds of the same estimates
        if getattr(args, name) > high:
            raise CliError(flag, f"must be at most {high:,} (the bound train.py has for it), got "
                                 f"{getattr(args, name)}")
    if args.mc_fences * args.mc_steps > MAX_MONTE_CARLO_STEPS:
        raise CliError("--mc-steps", f"--mc-fences x --mc-steps = {args.mc_fences} x "
                                     f"{args.mc_steps}; at most {MAX_MONTE_CARLO_STEPS:,} "
                                     f"robot-steps per estimate")
    out = Path(args.out)
    if args.rllib is not None:
        try:
            import ray.rllib  # noqa: F401  (a clear error where RLlib is not installed)

            from agents.training.rllib import train_rllib
        except ImportError as err:
            raise CliError("--rllib", f"RLlib is not installed in this environment ({err}); "
                                      f"use the venv of make test-rllib") from None
        rllib = train_rllib(args.rllib, out, iterations=args.iterations, seed=args.seed)
        for it in rllib["iterations"]:
            print(f"iteration {it['iteration']}: {it['env_steps']} env steps, "
                  f"{it['seconds']:.0f}s, robots' exact strong {it['exact_strong']:.4f}, "
                  f"returns {it['returns']}")
        print(f"wrote {out.resolve() / 'rllib_result.json'}")
        return 0

    from agents.training.attacker import AttackerConfig
    from agents.training.self_play import SelfPlayConfig
    from fence_patrol.reports.exploitability import run_exploitability

    result = run_exploitability(out, fences=args.fences, patrols=args.patrols, views=args.views,
                                attacker=AttackerConfig(updates=args.updates, seed=args.seed,
                                                        trainer=args.trainer),
                                selfplay=SelfPlayConfig(rounds=args.rounds, seed=args.seed),
                                mc_fences=args.mc_fences, mc_steps=args.mc_steps,
                                seed=args.seed, log=lambda msg: print(msg, flush=True))
    for fence in result.fences:
        print(f"{fence.name}: self-play final strong {fence.self_play['final_strong']:.4f} "
              f"(optimum {fence.optimum:.4f})")
    print(f"wrote {out.resolve() / 'report.md'}, report.html, exploitability.json")
    return 0
