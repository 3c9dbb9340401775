"""The `ccb` command line: `ccb <verb> ...`, each verb with `--json PATH`.

Bad input ends in one sentence on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import signal
import sys
import time
from pathlib import Path

# Only what starting needs is imported here: a signal before `run` installs its handlers
# would meet Python's defaults (a traceback, or a silent death).
from ccb.errors import CcbError, short
from ccb.malloc import reexec_tuned

EXIT_BAD_INPUT = 2
STOP_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")  # each stops the work and keeps the results


class Stopped(BaseException):
    """A stop signal arrived. A BaseException, like KeyboardInterrupt, so no `except
    Exception` swallows it on its way out, and every `finally` (stopping workers, closing
    checkpoints) runs."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _stop(signum, _frame) -> None:
    for name in STOP_SIGNALS:  # once: a second signal must not interrupt the cleanup
        signal.signal(getattr(signal, name), signal.SIG_IGN)
    raise Stopped(signum)


def _stopped(signum: int) -> int:
    """Say how the run stopped; the exit status, 128 + the signal."""
    for name in STOP_SIGNALS:
        signal.signal(getattr(signal, name), signal.SIG_IGN)
    said = "interrupted" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}"
    _say(f"ccb: {said}")
    return 128 + signum


class _Help(argparse.HelpFormatter):
    """Help that states each option's default, unless its help states it already or there
    is none to state (a flag's False, an unset option's None)."""

    def _get_help_string(self, action) -> str:
        text, default = action.help or "", action.default
        if (
            not action.option_strings
            or "default" in text
            or any(default is none for none in (None, False, argparse.SUPPRESS))
            or default == []
        ):
            return text
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one sentence, like every other error, and
    shows every default in its help (`_Help`)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", _Help)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        raise CcbError(f"{message} (see `{self.prog} --help`)")


def _bounded(convert, noun: str, low, high, what: str):
    """An argparse type: `convert(text)` within [low, high] (so never NaN); `noun` names the
    kind of value and `what` the range in messages."""

    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {noun}, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text.strip()}")
        return value

    return parse


def _integer(low: int, high: int, what: str | None = None):
    """An argparse type: an integer in [low, high]."""
    return _bounded(int, "an integer", low, high, what or f"an integer in [{low}, {high}]")


def _number(low: float, high: float):
    """An argparse type: a real number in [low, high]."""
    return _bounded(float, "a number", low, high, f"a number in [{low:g}, {high:g}]")


def _open_unit(text: str) -> float:
    """An argparse type: a number strictly between 0 and 1."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text.strip()}")
    return value


def _path(text: str) -> Path:
    """An argparse type: a path, never empty (`Path("")` would be the current directory)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a path, got an empty string")
    return Path(text)


def _seed():
    """An argparse type: a seed (ccb.estimators, imported as the parser is built, not when
    this module is: see the imports above)."""
    from ccb.estimators import MAX_SEED

    return _integer(0, MAX_SEED, "a non-negative integer below 2**63")


QUIET = "no progress bars"
RUNS = Path("runs")  # `assemble` without --json: one directory per run in here
RUN_JSON = "assemble.json"
PIECE = "a piece: swivel_chair, table, stool, or one on --furniture-path"


def _add_furniture_path(p) -> None:
    p.add_argument(
        "--furniture-path", type=_path, action="append", metavar="DIR",
        help="look for pieces (NAME.sdf and NAME.yaml) here too, after the shipped ones and "
        "before $CCB_FURNITURE_PATH (repeatable)",
    )  # fmt: skip


def _add_robot(p, note: str = "") -> None:
    p.add_argument(
        "--robot", metavar="NAME|FILE",
        help="a shipped robot (baxter, panda) or a robot description YAML (default baxter)"
        + (f"; {note}" if note else ""),
    )  # fmt: skip
    p.add_argument("--arm", metavar="NAME", help="the arm that works (default: the robot's first)")


def _robot_arm(args) -> str:
    """The arm of --robot and --arm as "<robot>/<arm>", checked (a ModelError if not)."""
    from ccb.models.robot import DEFAULT_ROBOT, load_robot

    robot = load_robot(DEFAULT_ROBOT if args.robot is None else args.robot)
    return f"{robot.name}/{robot.arm(args.arm).name}"


def _add_basis(p) -> None:
    p.add_argument(
        "--basis", type=_path, metavar="FILE",
        help="a causal control basis YAML (default: the shipped furniture basis)",
    )  # fmt: skip


def _basis(args):
    """The --basis file's basis, or None for the shipped one."""
    if args.basis is None:
        return None
    from ccb.basis import CausalControlBasis

    return CausalControlBasis.from_yaml(args.basis)


def _furniture_path(args) -> list[str] | None:
    """The --furniture-path directories, or None when none was given."""
    return None if args.furniture_path is None else [str(d) for d in args.furniture_path]


def _add_live(p) -> None:
    p.add_argument(
        "--meshcat", action="store_true",
        help="show the run live in Meshcat (its URL is printed); afterwards keep the server "
        "open until Enter or Ctrl-C",
    )  # fmt: skip
    p.add_argument(
        "--rate", type=_number(0.0, 1000.0), metavar="R",
        help="with --meshcat: simulated seconds per wall second (default 1.0, real time; "
        "0: as fast as possible)",
    )  # fmt: skip


def _live(args):
    """The live Meshcat of --meshcat, its URL printed on a line of its own, and the
    Simulator's target realtime rate of --rate; (None, None) without --meshcat."""
    if not args.meshcat:
        if args.rate is not None:
            raise CcbError("--rate paces the live view: give it with --meshcat")
        return None, None
    from ccb.diagrams.recording import start_meshcat

    meshcat = start_meshcat()
    print(f"Meshcat: {meshcat.web_url()}", flush=True)  # before any progress bar starts
    args.live_meshcat = meshcat  # main() keeps it serving once the report is written
    return meshcat, 1.0 if args.rate is None else args.rate


def _keep_serving(meshcat) -> None:
    """Keep the live Meshcat open until a line or the end of stdin (at once when stdin is
    not a terminal and nothing writes to it); Ctrl-C stops as any run does."""
    if meshcat is None:
        return
    print(
        f"Meshcat stays open at {meshcat.web_url()}: press Enter or Ctrl-C to close it", flush=True
    )
    try:
        if sys.stdin is not None:
            sys.stdin.readline()
    except (OSError, ValueError):  # a closed or unreadable stdin: nothing will ever come
        pass


def _add_station(sub) -> None:
    p = sub.add_parser("station", help="build a station, hold still for 2 s, record it")
    # No defaults here: a flag overrides the --scenario file, whose defaults are the Scenario's.
    p.add_argument("--furniture", help=f"{PIECE} (default swivel_chair)")
    _add_furniture_path(p)
    _add_robot(p)
    p.add_argument("--seed", type=_seed(), help="default 0")
    p.add_argument("--scenario", type=_path, help="scenario YAML (flags override it)")
    p.add_argument("--duration", type=_number(1e-3, 3600.0), default=2.0, help="[s] simulated")
    p.add_argument("--record", type=_path, help="write a Meshcat HTML recording here")
    _add_live(p)
    p.add_argument("--json", type=_path, help="write the station's bodies, frames and poses here")
    p.set_defaults(run=_run_station)


def _run_station(args) -> dict:
    from ccb.diagrams.scenario import load_scenario
    from ccb.diagrams.station import run_station

    scenario = load_scenario(
        args.scenario, furniture=args.furniture, furniture_path=_furniture_path(args),
        seed=args.seed, robot=args.robot, arm=args.arm,
    )  # fmt: skip
    meshcat, rate = _live(args)
    report = run_station(
        scenario, duration=args.duration, record=args.record, meshcat=meshcat, realtime_rate=rate
    )
    print(
        f"station {scenario.furniture} (seed {scenario.seed}, {report['robot']}): "
        f"{len(report['parts'])} parts, "
        f"built in {report['build_s']:.2f} s, {report['duration_s']:.1f} s simulated in "
        f"{report['sim_wall_s']:.2f} s ({report['step_us']:.0f} µs per plant step)"
    )
    if args.record:
        print(f"recording: {args.record} ({report['recording_bytes'] / 1e6:.1f} MB)")
    return report


def _add_compose(sub) -> None:
    from ccb.estimates import STARTS
    from ccb.estimators import MAX_STEPS

    p = sub.add_parser("compose", help="run one composition of controllers in the station")
    p.add_argument(
        "--furniture", help=f"{PIECE} (default: swivel_chair for insert, table for screw)"
    )
    _add_furniture_path(p)
    _add_basis(p)
    _add_robot(p)
    p.add_argument("--action", default="insert", help="a connect action of the basis")
    p.add_argument(
        "--starts", choices=STARTS, default="ready",
        help="ready: a few cm above the target, as execution starts a connect; uniform: "
        "anywhere within the joint limits, as the paper's walkouts start",
    )  # fmt: skip
    p.add_argument("--composition", required=True, help='e.g. "pos ◁ rot" (or "pos <| rot")')
    p.add_argument("--part", help="the held part (default: column for insert, leg0 for screw)")
    p.add_argument("--seed", type=_seed(), help="default 0")
    p.add_argument(
        "--steps", type=_integer(1, MAX_STEPS), default=300, help="controller updates, at most"
    )
    p.add_argument("--scenario", type=_path, help="scenario YAML (flags override it)")
    p.add_argument("--record", type=_path, help="write a Meshcat HTML recording here")
    _add_live(p)
    p.add_argument("--json", type=_path, help="write the run's potentials and outcome here")
    p.set_defaults(run=_run_compose)


def _run_compose(args) -> dict:
    from ccb.composition import Composition
    from ccb.diagrams.compose import run_compose
    from ccb.diagrams.scenario import load_scenario
    from ccb.estimators import DEFAULT_FURNITURE, default_furniture

    furniture = args.furniture
    if furniture is None and args.scenario is None and args.action in DEFAULT_FURNITURE:
        furniture = default_furniture(args.action)  # the piece whose connections it makes
    scenario = load_scenario(
        args.scenario, furniture=furniture, furniture_path=_furniture_path(args),
        seed=args.seed, robot=args.robot, arm=args.arm,
    )  # fmt: skip
    composition = Composition.parse(args.composition)
    meshcat, rate = _live(args)
    r = run_compose(
        scenario,
        args.action,
        composition,
        _basis(args),
        steps=args.steps,
        part=args.part,
        record=args.record,
        meshcat=meshcat,
        realtime_rate=rate,
        starts=args.starts,
    )
    outcome = "met" if r["met"] else "bad progress" if r["bad_progress"] else "partial"
    if r["bad_progress"] and args.starts == "uniform":
        outcome += f" ({_uniform_bad_progress(args, r['composition'], scenario)})"
    potentials = ", ".join(f"{n} {v:.3g}" for n, v in r["potentials"].items())
    print(
        f"{r['composition']} ({args.action} {r['part']} into {r['target']}, seed {scenario.seed}): "
        f"{outcome} after {r['updates']} updates, φ̃ {potentials}; "
        f"{r['sim_s']:.1f} s simulated in {r['wall_s']:.1f} s"
    )
    if args.record:
        print(f"recording: {args.record} ({r['recording_bytes'] / 1e6:.1f} MB)")
    return r


def _uniform_bad_progress(args, label: str, scenario) -> str:
    """Why a uniform start's bad progress is no surprise: how often the shipped uniform
    walkouts of `label` end so, when a table for this action, piece and arm ships."""
    from ccb.estimates import EstimateTable, default_estimates_path
    from ccb.estimators import DEFAULT_FURNITURE

    hint = "--starts ready starts as execution does"
    path = default_estimates_path(args.action, "uniform", scenario.robot_arm())
    shipped = args.basis is None and path.exists()
    if shipped and DEFAULT_FURNITURE.get(args.action) == scenario.furniture:
        e = next((e for e in EstimateTable.load(path).estimates if e.label == label), None)
        if e is not None:
            return (
                f"expected from uniform starts: {e.bad_progress} of the shipped {e.n} uniform "
                f"walkouts of {label} end so ({e.bad_progress / e.n:.0%}); {hint}"
            )
    return f"common from uniform starts; {hint}"


def _add_estimate(sub) -> None:
    from ccb.estimates import FIDELITIES, METHODS, STARTS
    from ccb.estimators import (
        DEFAULT_READY_NOISE,
        DEFAULT_WALKOUTS,
        MAX_STEPS,
        MAX_WALKOUTS,
        MAX_WORKERS,
    )
    from ccb.settings import MAX_OBSTACLES

    p = sub.add_parser("estimate", help="estimate P̂(s'|s,a) of every composition of an action")
    p.add_argument("action", help="a connect action of the basis (insert, screw)")
    _add_basis(p)
    p.add_argument(
        "--walkouts", type=_integer(1, MAX_WALKOUTS),
        help=f"per composition (default: {DEFAULT_WALKOUTS}; online runs one: it is "
        "deterministic from its start)",
    )  # fmt: skip
    p.add_argument(
        "--seed", type=_seed(), default=0, help="walkout k of composition a draws from (seed, a, k)"
    )
    p.add_argument(
        "--workers", type=_integer(1, MAX_WORKERS), help="local processes (default: all cores)"
    )
    p.add_argument("--scheduler", metavar="ADDR", help="a Dask scheduler, tcp://HOST:PORT")
    p.add_argument("--method", choices=METHODS, default="walkout", help="the estimator")
    p.add_argument(
        "--fidelity", choices=FIDELITIES, default="dynamic", help="the walkouts' simulation"
    )
    p.add_argument(
        "--starts", choices=STARTS, default="uniform", help="the paper's (uniform) or execution's"
    )
    p.add_argument(
        "--ready-noise",
        type=_number(0.0, math.pi),
        default=DEFAULT_READY_NOISE,
        help="[rad] per joint, for ready starts",
    )
    p.add_argument(
        "--steps", type=_integer(1, MAX_STEPS), default=300, help="T: updates per walkout"
    )
    p.add_argument(
        "--time-step",
        type=_number(1e-6, 1.0),
        help="[s] the dynamic walkout plant step (default 0.05)",
    )
    p.add_argument(
        "--furniture", help=f"{PIECE} (default: swivel_chair for insert, table for screw)"
    )
    _add_furniture_path(p)
    _add_robot(p)
    p.add_argument(
        "--scenario", type=_path,
        help="scenario YAML: its composer settings, robot, arm and walkout settings",
    )  # fmt: skip
    p.add_argument(
        "--recovery", action="store_true",
        help="estimate the recovery chains (the escape, then each composition) instead",
    )  # fmt: skip
    p.add_argument(
        "--obstacles", type=_integer(0, MAX_OBSTACLES), default=0, metavar="K",
        help="boxes placed across each walkout's path; the table counts their contacts",
    )  # fmt: skip
    p.add_argument(
        "--records", type=_path, metavar="FILE",
        help="also write the walkouts' states and outcomes (.npz), for `ccb evaluate --train`",
    )  # fmt: skip
    p.add_argument("--out", type=_path, help="write the table here; its checkpoint goes beside it")
    p.add_argument("--json", type=_path, help="write the summary here")
    p.add_argument("--resume", action="store_true", help="continue the checkpoint of --out")
    _add_adaptive(p)
    p.set_defaults(run=_run_estimate)


ADAPTIVE_FLAGS = ("epsilon", "confidence", "max_walkouts", "first", "batch")


def _add_adaptive(p) -> None:
    from ccb import adaptive as a
    from ccb.estimators import MAX_WALKOUTS

    walkouts = _integer(1, MAX_WALKOUTS)
    p.add_argument(
        "--adaptive", action="store_true",
        help="run walkouts in rounds until the choice is made: the chosen composition's P̂ "
        "within --epsilon of the best's, with probability --confidence (LUCB; see ccb.adaptive)",
    )  # fmt: skip
    p.add_argument(
        "--epsilon", type=_open_unit, metavar="ε",
        help=f"with --adaptive: the P̂ the choice may lose (default {a.DEFAULT_EPSILON})",
    )  # fmt: skip
    p.add_argument(
        "--confidence", type=_open_unit, metavar="C",
        help=f"with --adaptive: the probability the choice is that good (default "
        f"{a.DEFAULT_CONFIDENCE})",
    )  # fmt: skip
    p.add_argument(
        "--max-walkouts", type=walkouts, metavar="N",
        help=f"with --adaptive: per composition, at most (default {a.DEFAULT_MAX_WALKOUTS})",
    )  # fmt: skip
    p.add_argument(
        "--first", type=_integer(2, MAX_WALKOUTS), metavar="N0",
        help=f"with --adaptive: walkouts of every composition in the first round (default "
        f"{a.DEFAULT_FIRST})",
    )  # fmt: skip
    p.add_argument(
        "--batch", type=walkouts, metavar="B",
        help=f"with --adaptive: more walkouts per chosen composition in each later round "
        f"(default {a.DEFAULT_BATCH})",
    )  # fmt: skip


def _adaptive(args):
    """The `ccb.adaptive.Adaptive` settings of --adaptive and its flags, or None without
    it; CcbError, naming the flags, for flags that do not go together."""
    given = [f"--{k.replace('_', '-')}" for k in ADAPTIVE_FLAGS if getattr(args, k) is not None]
    if not args.adaptive:
        if given:
            raise CcbError(f"{given[0]} is a setting of --adaptive: add --adaptive or drop it")
        return None
    if args.method != "walkout":
        raise CcbError(
            f"--adaptive stops walkouts once the choice is made: it is for --method walkout, "
            f"not {args.method}"
        )
    if args.walkouts is not None:
        raise CcbError(
            "--adaptive chooses how many walkouts each composition gets: give --max-walkouts "
            "instead of --walkouts"
        )
    from ccb.adaptive import Adaptive

    settings = Adaptive(
        **{k: getattr(args, k) for k in ADAPTIVE_FLAGS if getattr(args, k) is not None}
    )
    if settings.max_walkouts < settings.first:
        raise CcbError(
            f"--max-walkouts {settings.max_walkouts} is below --first, the first round's "
            f"{settings.first} walkouts of every composition"
        )
    return settings.validate()


def _run_estimate(args) -> dict:
    from ccb.diagrams.runner import run_estimate
    from ccb.estimates import format_table
    from ccb.estimators import EstimateRequest, checkpoint_path, read_checkpoint

    if args.resume and args.out is None:
        raise CcbError("--resume needs --out: the checkpoint lives beside the table")
    if args.method == "online" and args.walkouts not in (None, 1):
        raise CcbError(
            "--method online runs one walkout per composition (it is deterministic from its "
            "one start): drop --walkouts"
        )
    adaptive = _adaptive(args)
    checkpoint = checkpoint_path(args.out) if args.out else None
    kept = read_checkpoint(checkpoint)[1] if args.resume else []  # before this run
    request = EstimateRequest(
        args.action, method=args.method, fidelity=args.fidelity, n=args.walkouts,
        seed=args.seed, steps=args.steps, starts=args.starts, ready_noise=args.ready_noise,
        time_step=args.time_step, furniture=args.furniture,
        furniture_path=tuple(map(str, args.furniture_path or ())), recovery=args.recovery,
        adaptive=adaptive, obstacles=args.obstacles,
    )  # fmt: skip
    from ccb.diagrams.scenario import load_scenario

    scenario = load_scenario(args.scenario, robot=args.robot, arm=args.arm)
    started = time.perf_counter()
    table = run_estimate(
        request, _basis(args), scenario=scenario, workers=args.workers, scheduler=args.scheduler,
        checkpoint=checkpoint, resume=args.resume, progress=not args.quiet, records=args.records,
    )  # fmt: skip
    wall = time.perf_counter() - started
    n = {e.label: e.n for e in table.estimates}
    held = sum(r.index < n.get(r.composition_label, 0) for r in kept)  # those the table used
    if args.out:
        table.save(args.out)
    print(format_table(table), end="")
    print(_estimate_done(args.method, sum(e.n for e in table.estimates), held, wall), end="")
    print(f"; table: {args.out}" if args.out else "")
    return {**table.summary_dict(), "wall_s": wall}


def _add_evaluate(sub) -> None:
    from ccb.diagrams.evaluate import DEFAULT_PAIRS, DEFAULT_SWITCHES, MAX_SWITCHES
    from ccb.estimates import FIDELITIES, STARTS
    from ccb.estimators import DEFAULT_READY_NOISE, MAX_STEPS, MAX_WALKOUTS, MAX_WORKERS

    p = sub.add_parser(
        "evaluate", help="judge the selectors (global, conditioned, oracle, recovery) on pairs"
    )
    p.add_argument("action", help="a connect action of the basis (insert, screw)")
    _add_basis(p)
    p.add_argument(
        "--walkouts", type=_integer(1, MAX_WALKOUTS), default=DEFAULT_PAIRS,
        help="test pairs (s, s'); every entry runs from each",
    )  # fmt: skip
    p.add_argument(
        "--fidelity", choices=FIDELITIES, default="dynamic", help="the walkouts' simulation"
    )
    p.add_argument(
        "--seed",
        type=_seed(),
        default=1,
        help="pair k draws from (seed, k), disjoint from training",
    )
    p.add_argument(
        "--starts", choices=STARTS, default="uniform", help="the paper's (uniform) or execution's"
    )
    p.add_argument(
        "--ready-noise", type=_number(0.0, math.pi), default=DEFAULT_READY_NOISE,
        help="[rad] per joint, for ready starts",
    )  # fmt: skip
    p.add_argument(
        "--steps", type=_integer(1, MAX_STEPS), default=300, help="T: updates per walkout"
    )
    p.add_argument(
        "--time-step", type=_number(1e-6, 1.0), help="[s] the walkout plant step (default 0.05)"
    )
    p.add_argument(
        "--train", type=_path, action="append", metavar="FILE",
        help="training records (`ccb estimate --records`; repeatable; default: the shipped ones)",
    )  # fmt: skip
    p.add_argument(
        "--switches", type=_integer(0, MAX_SWITCHES), default=DEFAULT_SWITCHES,
        help="K: the recovery's re-selections after a stall, at most",
    )  # fmt: skip
    p.add_argument(
        "--workers", type=_integer(1, MAX_WORKERS), help="local processes (default: all cores)"
    )
    p.add_argument("--scheduler", metavar="ADDR", help="a Dask scheduler, tcp://HOST:PORT")
    p.add_argument(
        "--furniture", help=f"{PIECE} (default: swivel_chair for insert, table for screw)"
    )
    _add_furniture_path(p)
    _add_robot(p)
    p.add_argument(
        "--scenario", type=_path, help="scenario YAML: its composer, robot and walkout settings"
    )
    p.add_argument("--json", type=_path, required=True, help="write the report here")
    p.add_argument("--resume", action="store_true", help="continue the checkpoint beside --json")
    p.set_defaults(run=_run_evaluate)


def _run_evaluate(args) -> dict:
    from ccb.diagrams.evaluate import EvaluateRequest, format_report, run_evaluate
    from ccb.diagrams.scenario import load_scenario
    from ccb.estimators import checkpoint_path

    request = EvaluateRequest(
        args.action, n=args.walkouts, fidelity=args.fidelity, seed=args.seed, steps=args.steps,
        starts=args.starts,
        ready_noise=args.ready_noise, time_step=args.time_step, furniture=args.furniture,
        furniture_path=tuple(map(str, args.furniture_path or ())),
        train=tuple(map(str, args.train or ())), switches=args.switches,
    )  # fmt: skip
    scenario = load_scenario(args.scenario, robot=args.robot, arm=args.arm)
    report = run_evaluate(
        request, _basis(args), scenario=scenario, workers=args.workers, scheduler=args.scheduler,
        checkpoint=checkpoint_path(args.json), resume=args.resume, progress=not args.quiet,
    )  # fmt: skip
    print(format_report(report), end="")
    return report


def _estimate_done(method: str, total: int, held: int, wall: float) -> str:
    """What the run did: `total` walkouts (point-wise: updates) in the table, `held` of
    them already in the checkpoint it resumed, in `wall` seconds."""
    unit = "update" if method == "pointwise" else "walkout"
    units = f"{unit}{'s' * (total != 1)}"
    if held >= total:
        return f"the run was already finished: its checkpoint holds all {total} {units}"
    ran = total - held
    line = f"{ran} {unit}{'s' * (ran != 1)} in {wall:.1f} s ({ran / wall:.1f}/s)"
    return line + (f", after the {held} the checkpoint held" if held else "")


def _add_plan(sub) -> None:
    p = sub.add_parser("plan", help="plan the symbolic assembly of a furniture with pyperplan")
    p.add_argument("furniture", help=PIECE)
    _add_furniture_path(p)
    _add_basis(p)
    p.add_argument(
        "--goal-scene", type=_path, help="infer the goal from this assembled scene (YAML)"
    )
    p.add_argument(
        "--domain-out", type=_path, metavar="FILE",
        help="write the PDDL domain generated from the basis here (before planning)",
    )  # fmt: skip
    _add_robot(p, "the plan is the same for every robot: checked and recorded")
    p.add_argument("--json", type=_path, help="write the plan here")
    p.set_defaults(run=_run_plan)


def _run_plan(args) -> dict:
    from ccb.models.furniture import load_furniture
    from ccb.pddl import domain_pddl, plan

    spec = load_furniture(args.furniture, args.furniture_path or ())
    basis = _basis(args)
    robot = _robot_arm(args)
    if args.domain_out is not None:  # before planning: if no plan is found, it shows why
        from ccb.io import atomic_write_text

        try:
            atomic_write_text(args.domain_out, domain_pddl(basis))
        except OSError as e:
            raise CcbError(f"cannot write {args.domain_out}: {e.strerror or e}") from None
    if args.goal_scene is None:
        goal = tuple((c.part, c.target) for c in spec.connections)
    else:
        from ccb.diagrams.scene import goal_from_scene

        goal = goal_from_scene(spec, args.goal_scene)
    found = plan(spec, goal=goal, basis=basis)
    if found.actions:
        print(found)
    print(
        f"{len(found.actions)} actions for {spec.name} in {found.planning_s * 1e3:.1f} ms; goal: "
        + ", ".join(f"{part} → {target}" for part, target in goal)
    )
    if args.domain_out is not None:
        print(f"domain: {args.domain_out}")
    return {
        "furniture": spec.name,
        "plan": [str(a) for a in found.actions],
        "planning_s": found.planning_s,
        "goal": [list(pair) for pair in goal],
        "robot": robot,
    }


def _add_assemble(sub) -> None:
    from ccb.diagrams.trials import MAX_TRIALS, METHODS, RETRIES

    p = sub.add_parser("assemble", help="plan, select and execute assembly trials (Tables III-IV)")
    p.add_argument("furniture", help=PIECE)
    _add_furniture_path(p)
    _add_basis(p)
    _add_robot(p)
    p.add_argument("--trials", type=_integer(1, MAX_TRIALS), default=1, help="trials")
    p.add_argument("--seed", type=_seed(), default=0, help="trial k uses seed + k")
    p.add_argument(
        "--estimates", type=_path, nargs="+", action="extend", default=[], metavar="FILE",
        help="estimate tables (default: the shipped ones, from 500 dynamic walkouts)",
    )  # fmt: skip
    p.add_argument("--method", choices=METHODS, default="estimates", help="composition selection")
    p.add_argument(
        "--train", type=_path, action="append", metavar="FILE",
        help="with --method conditioned: training records (`ccb estimate --records`, dynamic "
        "walkouts; repeatable; default: the shipped ones from ready starts)",
    )  # fmt: skip
    p.add_argument(
        "--retry", choices=RETRIES, help="after a failed connect (default: the scenario's, same)"
    )
    p.add_argument("--scenario", type=_path, help="scenario YAML of every trial (seed: per trial)")
    p.add_argument(
        "--bump", type=_number(0.0, math.pi), default=0.0, metavar="RAD",
        help="turn every arm joint by U[-RAD, RAD] as each connect starts (calibration runs)",
    )  # fmt: skip
    p.add_argument("--record", type=_path, help="record the first trial to this Meshcat HTML")
    _add_live(p)
    p.add_argument(
        "--json", type=_path,
        help="write the trials and summary here (default: a fresh directory per run, "
        f"{RUNS}/assemble-<time>-<pid>/{RUN_JSON})",
    )  # fmt: skip
    p.add_argument(
        "--resume", action="store_true",
        help=f"keep the trials the results hold (without --json: the newest run in {RUNS}/)",
    )  # fmt: skip
    p.set_defaults(run=_run_assemble)


def _run_assemble(args) -> dict:
    from tqdm import tqdm

    from ccb.diagrams.trials import run_trials

    results = _trials_path(args)
    meshcat, rate = _live(args)

    def line(t: dict) -> None:
        connects = "; ".join(
            f"{c['action'].strip('()')}: "
            + "".join("✓" if a["success"] else "✗" for a in c["attempts"])
            for c in t["connects"]
        )
        outcome = "success" if t["success"] else f"FAILED ({t.get('failure') or 'unknown'})"
        tqdm.write(
            f"seed {t['seed']}: {outcome}; {connects or 'no connects'}; planning "
            f"{t['planning_s'] * 1e3:.1f} ms, selection {t['selection_s'] * 1e3:.2f} ms, "
            f"execution {t['execution_s']:.1f} s ({t['sim_s']:.1f} s simulated)"
        )

    report = run_trials(
        args.furniture, args.trials, args.seed, estimates_paths=args.estimates,
        method=args.method, train=args.train or (), retry=args.retry, record=args.record,
        results=results, resume=args.resume, progress=not args.quiet, on_trial=line, bump=args.bump,
        furniture_path=args.furniture_path or (), basis=_basis(args), scenario=args.scenario,
        robot=args.robot, arm=args.arm, meshcat=meshcat, realtime_rate=rate,
    )  # fmt: skip
    from ccb.stats import wilson_interval

    def _rate(hits: list) -> str:  # a success rate, its count and 95 % Wilson interval
        if not hits:
            return "n/a"
        lo, hi = wilson_interval(sum(hits), len(hits))
        return (
            f"{sum(hits) / len(hits):.3f} ({sum(hits)}/{len(hits)}, 95 % CI [{lo:.2f}, {hi:.2f}])"
        )

    s, trials = report["summary"], report["trials"]
    attempts = [a["success"] for t in trials for c in t["connects"] for a in c["attempts"]]
    firsts = [c["attempts"][0]["success"] for t in trials for c in t["connects"] if c["attempts"]]
    tasks = [t["success"] for t in trials]
    p_hat = "n/a" if s["mean_p_hat"] is None else f"{s['mean_p_hat']:.3f}"
    rows = [
        ("connect success rate", _rate(attempts)),
        ("task success rate", _rate(tasks)),
        ("mean planning time", f"{s['planning_s']:.4f} s"),
        ("mean selection time", f"{s['selection_s']:.6f} s"),
        ("mean execution time", f"{s['execution_s']:.1f} s wall, {s['sim_s']:.1f} s simulated"),
        ("mean p̂ of the chosen", f"{p_hat}; first-attempt connect success {_rate(firsts)}"),
    ]
    first, last = trials[0]["seed"], trials[-1]["seed"]
    seeds = f"seeds {first}..{last}" if len(trials) > 1 else f"seed {first}"
    print(f"{report['furniture']}: {len(trials)} trial{'s' * (len(trials) > 1)} ({seeds})")
    for name, value in rows:
        print(f"  {name:<{22 + name.count(chr(0x302))}} {value}")  # p̂ has a combining mark
    failed = [str(t["seed"]) for t in trials if not t["success"]]
    if failed:
        print(f"FAILED: {len(failed)} of {len(trials)} trials (seeds {', '.join(failed)})")
    print(
        f"results: {args.json} (trials: {results})"
        + (f"; recording: {args.record}" if args.record else "")
    )
    return {**report, "results": str(results)}


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="measure walkout, update, planning and assembly speed")
    p.add_argument("--quick", action="store_true", help="a few repeats: 1.5 min on 2 cores")
    _add_robot(p)
    p.add_argument("--json", type=_path, help="write every figure here")
    p.set_defaults(run=_run_bench)


def _run_bench(args) -> dict:
    from ccb.diagrams.bench import run_bench, summary

    report = run_bench(quick=args.quick, robot=args.robot, arm=args.arm, progress=not args.quiet)
    print("\n".join(summary(report)))
    return report


def _add_fidelity(sub) -> None:
    from ccb.diagrams.fidelity import ACTIONS, DEFAULT_PAIRS, VARIANTS
    from ccb.estimates import STARTS

    p = sub.add_parser(
        "fidelity", help="walkout plant variants against the station's step, on paired starts"
    )
    p.add_argument(
        "--pairs", type=_integer(1, 100_000), default=DEFAULT_PAIRS,
        help="paired starts per action and start distribution",
    )  # fmt: skip
    p.add_argument("--seed", type=_seed(), default=0, help="pair i draws from (seed, i)")
    p.add_argument(
        "--variant", action="append", choices=[v.name for v in VARIANTS], metavar="NAME",
        help="a plant variant to run (repeatable; default: all; 'default' always runs)",
    )  # fmt: skip
    p.add_argument("--action", action="append", choices=list(ACTIONS), help="default: both")
    p.add_argument("--starts", action="append", choices=STARTS, help="default: both")
    _add_robot(p)
    p.add_argument("--json", type=_path, required=True, help="write the report here")
    p.add_argument("--resume", action="store_true", help="continue the run log beside --json")
    p.set_defaults(run=_run_fidelity)


def _run_fidelity(args) -> dict:
    from ccb.diagrams.fidelity import (
        ACTIONS,
        VARIANTS,
        FidelityRequest,
        format_report,
        run_fidelity,
        variants_named,
    )
    from ccb.estimates import STARTS
    from ccb.estimators import checkpoint_path
    from ccb.models.robot import DEFAULT_ROBOT

    names = {"default", *(args.variant or [v.name for v in VARIANTS])}
    request = FidelityRequest(
        variants=variants_named(names), pairs=args.pairs, seed=args.seed,
        actions=tuple(dict.fromkeys(args.action or ACTIONS)),
        starts=tuple(dict.fromkeys(args.starts or STARTS)),
        robot=str(args.robot or DEFAULT_ROBOT), arm=args.arm or "",
    )  # fmt: skip
    say = None if args.quiet else (lambda text: print(text, file=sys.stderr, flush=True))
    report = run_fidelity(request, checkpoint_path(args.json), args.resume, say)
    print(format_report(report), end="")
    return report


def _trials_path(args) -> Path:
    """Where `assemble` keeps its trials as they end (for --resume): beside --json."""
    return args.json.with_name(args.json.name + ".trials.jsonl")


RUN_NAME = re.compile(r"assemble-(\d{8}-\d{6})-\d+(?:-(\d+))?")  # <local time>-<pid>[-k]


def _assemble_json(resume: bool) -> Path:
    """`assemble`'s --json when none is given: in a fresh run directory
    `RUNS/assemble-<local time>-<process id>[-k]/` (created when the run starts), so no run,
    not even one started in the same second, overwrites another's; with `resume`, the newest
    run's by its time, then its directory's modification time."""
    if resume:
        runs = [d for d in RUNS.glob("assemble-*") if d.is_dir() and RUN_NAME.fullmatch(d.name)]
        if not runs:
            raise CcbError(f"no run in {RUNS}/ to resume: name its --json")

        def order(run: Path):
            stamp, k = RUN_NAME.fullmatch(run.name).groups()
            return stamp, run.stat().st_mtime, int(k or 1)

        return max(runs, key=order) / RUN_JSON
    stamp, k = f"{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}", 1
    while (run := RUNS / (f"assemble-{stamp}" + (f"-{k}" if k > 1 else ""))).exists():
        k += 1  # the same process, again within the second
    return run / RUN_JSON


def _check_files(args) -> None:
    """Every file the verb will write, by the flag that names it, checked before any work
    starts (`ccb.io.check_outputs`), also against the files it reads."""
    from ccb.estimators import checkpoint_path
    from ccb.io import check_outputs, lock_path

    outputs: dict[str, Path | None] = {}
    if getattr(args, "out", None) is not None:
        if args.out.exists() and not args.out.is_file():
            raise CcbError(
                f"--out {args.out} must be a regular file: its checkpoint goes beside it."
            )
        checkpoint = checkpoint_path(args.out)
        outputs |= {"--out": args.out, "the checkpoint": checkpoint}
        outputs["the checkpoint's lock"] = lock_path(checkpoint)
    if args.verb == "evaluate":  # its checkpoint goes beside its report
        checkpoint = checkpoint_path(args.json)
        outputs |= {"the checkpoint": checkpoint, "the checkpoint's lock": lock_path(checkpoint)}
    if args.verb == "assemble":
        if args.json is None:
            args.json = _assemble_json(args.resume)
        if not args.json.name:  # ".", "/": no trials file beside it
            raise CcbError(f"--json {args.json} is a directory, not a file.")
        trials = _trials_path(args)
        outputs |= {"the trials file": trials, "the trials file's lock": lock_path(trials)}
    outputs |= {"--json": getattr(args, "json", None), "--record": getattr(args, "record", None)}
    outputs["--records"] = getattr(args, "records", None)
    outputs["--domain-out"] = getattr(args, "domain_out", None)
    inputs = {f"--estimates {p}": p for p in getattr(args, "estimates", [])}
    inputs |= {f"--train {p}": p for p in getattr(args, "train", None) or []}
    for flag in ("scenario", "goal_scene", "basis"):
        inputs[f"--{flag.replace('_', '-')}"] = getattr(args, flag, None)
    robot = getattr(args, "robot", None)  # a description's file, not a shipped robot's name
    if robot and Path(robot).suffix in (".yaml", ".yml"):
        inputs["--robot"] = Path(robot)
    if hasattr(args, "furniture_path"):  # no output may overwrite a piece on the path
        from ccb.models.furniture import furniture_files

        for name, yaml_path in furniture_files(args.furniture_path or ()).items():
            inputs[f"the piece {name}'s YAML"] = yaml_path
            inputs[f"the piece {name}'s SDFormat"] = yaml_path.with_suffix(".sdf")
    check_outputs(outputs, CcbError, inputs)


def build_parser() -> argparse.ArgumentParser:
    """The `ccb` argument parser, one sub-command per verb."""
    from importlib.metadata import version

    parser = _Parser(prog="ccb", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"ccb {version('ccb')}")
    parser.add_argument("--quiet", action="store_true", help=QUIET)
    sub = parser.add_subparsers(dest="verb", required=True, parser_class=_Parser)
    _add_station(sub)
    _add_compose(sub)
    _add_estimate(sub)
    _add_evaluate(sub)
    _add_plan(sub)
    _add_assemble(sub)
    _add_bench(sub)
    _add_fidelity(sub)
    for verb in sub.choices.values():  # after the verb too; unset, the one before it holds
        verb.add_argument("--quiet", action="store_true", default=argparse.SUPPRESS, help=QUIET)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one verb; returns the process exit status (128 + N after signal N)."""
    for stream in (sys.stdout, sys.stderr):  # "◁" and "P̂" on an ASCII-only terminal
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")
    try:
        args = build_parser().parse_args(argv)
        _check_files(args)
        started = time.perf_counter()
        report = args.run(args)
        if getattr(args, "json", None) and report is not None:
            report.setdefault("wall_s", time.perf_counter() - started)
            try:
                from ccb.io import atomic_write_json

                atomic_write_json(args.json, report)
            except OSError as e:
                raise CcbError(f"cannot write {args.json}: {e.strerror or e}") from None
        _keep_serving(getattr(args, "live_meshcat", None))
        return 0
    except CcbError as e:
        _say(f"ccb: error: {e}")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:  # main() called without run()'s handlers
        return _stopped(signal.SIGINT)
    except Stopped as e:
        return _stopped(e.signum)
    except BrokenPipeError:  # `ccb plan table | head`: the reader left; nothing to report
        sys.stderr.close()
        return 0
    except OSError as e:  # a file the user named cannot be read or written (--record PATH)
        where = f" {e.filename}" if e.filename else ""
        _say(f"ccb: error: {short(f'cannot access{where}: {e.strerror or e}')}")
        return EXIT_BAD_INPUT
    except Exception as e:  # a stop signal that a library turned into its own error
        stop = _stop_in(e)  # (pydrake's "ImportError: initialization failed")
        if stop is None:
            raise
        return _stopped(stop)


def _stop_in(error: BaseException) -> int | None:
    """The signal of a `Stopped` (or KeyboardInterrupt) in `error`'s chain of causes, or None."""
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        if isinstance(error, Stopped):
            return error.signum
        if isinstance(error, KeyboardInterrupt):
            return signal.SIGINT
        error = error.__cause__ or error.__context__
    return None


def _say(line: str) -> None:
    """One line on stderr, if stderr can take it (a full or closed stderr must not turn an
    exit status 2 into a traceback)."""
    try:
        print(line, file=sys.stderr)
    except (OSError, ValueError):
        pass


def run() -> None:
    """The ``ccb`` command: `main`, in a process with malloc tuned for Drake (`ccb.malloc`)."""
    for name in STOP_SIGNALS:  # first: a signal from here on gets its one line
        if signal.getsignal(getattr(signal, name)) is not signal.SIG_IGN:  # nohup's stays
            signal.signal(getattr(signal, name), _stop)
    stops = {getattr(signal, name) for name in STOP_SIGNALS}
    try:
        # Blocked across the re-execution (a blocked signal stays pending through exec,
        # where a handled one would meet the new process's defaults), delivered after it.
        signal.pthread_sigmask(signal.SIG_BLOCK, stops)
        reexec_tuned()
        signal.pthread_sigmask(signal.SIG_UNBLOCK, stops)
        code = main()
    except Stopped as e:  # before main() took over, or while it returned
        code = _stopped(e.signum)
    sys.exit(code)


if __name__ == "__main__":
    run()
