"""`ccb bench`: how fast the pieces run (issue 7: measure, do not optimise).

Every figure is ``{"median", "min", "max", "repeats"}`` over ``repeats`` repetitions, on one
robot's arm (``robot``: ``{"arm": "<robot>/<arm>", "sha256"}`` of its description; Baxter's
right by default), with that arm's shipped estimates for selection and assembly:

- ``walkouts_per_s``: walkouts per wall second, insert (2 compositions) and screw
  (6 compositions) mixed, ``n`` walkouts each, through `run_walkouts`, with 1 worker and
  with all cores (``os.cpu_count()``); early stops count as walkouts. Workers are warm: the
  runner keeps its pool and each worker its diagrams between runs, as a long estimate run
  amortises them. ``startup_s`` (seconds, one sample) is what that costs once: a cold run
  of one walkout per composition, starting the pool and building every diagram.
- ``montecarlo_per_s``: the same dynamic walkouts (same compositions, same start and goal from
  the same seeds) through Drake's ``MonteCarloSimulation``, which builds a fresh
  `WalkoutDiagram` and Simulator per sample; its output is the final composed potential φ_a.
  Its Python binding takes no parallelism argument, so it is serial: ``workers_all`` repeats
  the serial figure. ``montecarlo_agreement`` is the fraction of samples whose final φ_a
  equals the walkout runner's (1.0: the baseline ran the same walkouts).
  ``ratio_vs_montecarlo``: ccb's dynamic rate over that serial baseline, repetition by
  repetition.
- ``update_us``: one controller-and-composition update of ``pos ◁ rot`` inside the walkout
  diagram, at random configurations: the desired state the plant samples at an update
  instant, computed by the walkout's `CompiledComposition` (arm state, goal and grasp
  inputs; frame state, controllers and composition in one compiled call), less the plant's
  own cost of being set to a new q (timed alone);
  ``update_bare_us``: the same update outside any diagram (the kinematic walkouts' loop,
  `CompiledUpdate`);
  ``floor_us``: the control plant's own SetPositions + CalcPoseInWorld +
  CalcJacobianSpatialVelocity for that frame; ``update_over_floor``: update_us / floor_us;
  ``update_clearance_us``: the update of ``pos ◁ rot ◁ clearance`` in its walkout diagram
  (Python controllers, the `WitnessSystem`'s signed distances against the target at the
  goal), and ``clearance_over_update``: that over update_us.
- ``plant_step_us``: one step of the walkout plant alone (`WalkoutConfig.time_step`, one per
  update), in a Simulator with the arm's desired state fixed where it is.
- ``fidelity``: the walkout plant (`WalkoutConfig.time_step`, the default contact) against
  the station's step (`ccb.diagrams.fidelity`, whose study compares many plants) from the
  same paired starts, per action and start distribution: ``same_outcome``, the per-pair
  largest joint error [rad] over the update instants both reach (``path_error_rad``: median,
  p90, max), and the met fractions at the reference step (``met_reference``) and at the
  walkout step (``met``).
- ``adaptive``: adaptive estimates (``--adaptive``, ε 0.03 at 95 %, kinematic walkouts) of
  each action from seeds 1 to 20 against the fixed table of 500 walkouts per composition
  (seed 0): ``walkouts_used``, the fraction of the fixed table's walkouts each used, and
  ``same_decision``, the fraction whose choice is ε-best in the fixed table.
- ``planning_s``: pyperplan A* (`ccb.pddl.plan`) for the chair, the table and generated tables
  of 8, 16 and 32 legs; ``selection_us``: `EstimateTable.best()` on a shipped table (a
  lookup: the table ranks its estimates when it loads).
- ``assembly_wall_s`` and ``real_time_factor`` (simulated over wall seconds): one `run_trial`
  (seed 0) per furniture; ``--quick`` runs only the chair and reports the table as null.

Reading the output: rates (``*_per_s``) are higher-is-better, times (``*_us``, ``*_s``)
lower-is-better; read the median and use min..max as the noise band, which on a busy machine
can be wide. ``ratio_vs_montecarlo`` above 1 is the speed-up of reusing one Simulator per
composition (and, for ``workers_all``, of the process pool) over Drake's build-per-sample
Monte Carlo loop. ``update_over_floor`` says how much of a controller update is Python and
linear algebra beyond Drake's own kinematics (1 would be all Drake). ``real_time_factor``
above 1 means the assembly simulates faster than real time. ``--quick`` figures come from
few walkouts and repetitions: compare them with each other, not with a full run.
"""

from __future__ import annotations

import math
import os
import platform
import statistics
import time
import timeit
from collections import Counter
from dataclasses import dataclass, replace
from importlib import metadata

import numpy as np
from tqdm import tqdm

from ccb.adaptive import DEFAULT_BATCH, DEFAULT_FIRST, Adaptive
from ccb.basis import default_basis
from ccb.composer import CompiledUpdate, Composer, Progress
from ccb.composition import Composition
from ccb.estimates import load_estimates, walkout_seed
from ccb.models.robot import DEFAULT_ROBOT

from . import fidelity as study
from . import runner
from .adaptive import run_adaptive
from .runner import run_walkouts
from .walkout import STARTS, WalkoutConfig, WalkoutDiagram, WalkoutWorker

ACTIONS = {"insert": "swivel_chair", "screw": "table"}  # action -> furniture
PLANS = ("swivel_chair", "table", 8, 16, 32)  # furniture, or generated tables of n legs
ASSEMBLIES = ("swivel_chair", "table")


@dataclass(frozen=True)
class Scale:
    """How much to measure."""

    n: int  # walkouts per composition, per repetition
    repeats: int
    configurations: int  # random configurations per timed update loop
    plant_steps: int
    assemblies: tuple[str, ...]  # furniture to run a trial of; the others are null
    compositions: int | None = None  # per action, first ones (None: all)
    fidelity_walkouts: int = 2  # paired starts per composition, action and start distribution
    adaptive_seeds: int = 2  # adaptive estimates per action
    adaptive_walkouts: int = 40  # per composition: the fixed table's, the adaptive cap


QUICK = Scale(n=2, repeats=3, configurations=200, plant_steps=200, assemblies=("swivel_chair",))
FULL = Scale(
    n=10, repeats=5, configurations=1000, plant_steps=1000, assemblies=ASSEMBLIES,
    fidelity_walkouts=20, adaptive_seeds=20, adaptive_walkouts=500,
)  # fmt: skip
FIDELITY_KEYS = ("same_outcome", "path_error_rad", "met", "met_reference")


def stats(samples) -> dict:
    """{"median", "min", "max", "repeats"} of the samples."""
    samples = [float(s) for s in samples]
    return {
        "median": statistics.median(samples),
        "min": min(samples),
        "max": max(samples),
        "repeats": len(samples),
    }


def _configs(
    fidelity: str, scale: Scale, on: WalkoutConfig
) -> list[tuple[WalkoutConfig, list[str]]]:
    basis = default_basis()
    return [
        (
            replace(on, furniture=furniture, action=action, fidelity=fidelity),
            [c.label for c in basis.action_space(action)][: scale.compositions],
        )
        for action, furniture in ACTIONS.items()
    ]


def _startup_s(fidelity: str, workers: int, scale: Scale, seed: int, on: WalkoutConfig) -> float:
    """Wall seconds of a cold run of one walkout per composition of both actions: with all
    cores, starting the pool's processes; and building every worker's diagrams."""
    runner._local.__dict__.pop("workers", None)
    runner.shutdown_pools()
    started = time.perf_counter()
    for config, labels in _configs(fidelity, scale, on):
        run_walkouts(config, labels, 1, seed, workers=workers, progress=False)
    return time.perf_counter() - started


def _walkout_rate(fidelity: str, workers: int, scale: Scale, seed: int, on: WalkoutConfig):
    """(walkouts per wall second, the results) of one mixed run on the kept, warm workers."""
    started = time.perf_counter()
    results = []
    for config, labels in _configs(fidelity, scale, on):
        results += run_walkouts(config, labels, scale.n, seed, workers=workers, progress=False)
    return len(results) / (time.perf_counter() - started), results


def _montecarlo_rate(scale: Scale, seed: int, on: WalkoutConfig):
    """(walkouts per wall second, final φ_a of each) by Drake's MonteCarloSimulation."""
    from pydrake.common import RandomGenerator
    from pydrake.systems.analysis import MonteCarloSimulation, Simulator
    from pydrake.systems.framework import EventStatus

    from ccb.systems.composition import composition_status

    started = time.perf_counter()
    items = []
    for config, labels in _configs("dynamic", scale, on):
        worker = WalkoutWorker(config)
        items += [(worker, label, i) for label in labels for i in range(scale.n)]
    queue, current = iter(items), {}
    steps = items[0][0].config.steps
    period = items[0][0].config.settings.period

    def make_simulator(generator):
        worker, label, index = next(queue)
        composition = Composition.parse(label)
        rng = np.random.default_rng(walkout_seed(seed, label, index))
        q_start, q_goal, X_WT = worker.sample(rng)
        # RandomSimulation resets the context to the defaults: the start lives there (the
        # target's pose is a default parameter, fixed at construction).
        d = WalkoutDiagram(worker.config, worker.task, composition, worker.controllers, X_WT=X_WT)
        d.plant.SetDefaultPositions(d.arm, q_start)
        context = d.CreateDefaultContext()
        goals = worker.goals(q_start, q_goal)
        d.GetInputPort("grasp").FixValue(context, worker.X_GF)
        d.set_goals(context, goals)
        simulator = Simulator(d, context)
        status = d.composer.GetOutputPort("status")
        sub = d.composer.GetMyContextFromRoot(context)

        def monitor(_):  # the walkout's early stop, as in WalkoutWorker
            x = composition_status(status.Eval(sub))
            if x.met or x.bad_progress or x.updates >= steps:
                return EventStatus.ReachedTermination(d.composer, "walkout done")
            return EventStatus.DidNothing()

        simulator.set_monitor(monitor)
        current.update(diagram=d, context=context, simulator=simulator)
        return simulator

    def output(system, context):
        return current["diagram"].composer.status(context)["phi"]

    results = MonteCarloSimulation(
        make_simulator=make_simulator, output=output, final_time=(steps + 0.5) * period,
        num_samples=len(items), generator=RandomGenerator(seed),
    )  # fmt: skip
    return len(items) / (time.perf_counter() - started), [r.output for r in results]


def _agreement(results, phis) -> float:
    same = [
        math.isclose(r.phi_end, phi, rel_tol=1e-6, abs_tol=1e-9)
        for r, phi in zip(results, phis, strict=True)
    ]
    return sum(same) / len(same)


def _in_diagram(worker: WalkoutWorker, composition: Composition, q_goal, qs):
    """Two loops over the arm angles `qs` [rad] in `composition`'s walkout diagram (the
    target at the goal q_goal makes): the desired state the plant samples at an update
    instant (no update yet, so one is due), for a new measured q each time, through the
    composition's ports and caches; and setting q alone, the plant's own cost of its cache
    invalidation, which is taken off."""
    goals = worker.goals(q_goal, q_goal)
    run = worker._simulation(composition)
    d, context = run.diagram, run.context
    d.set_goals(context, goals)
    d._set_target_pose(run.plant_context, worker._target_pose(q_goal))
    context.SetTime(0.0)
    run.simulator.Initialize()
    desired, sub = d.composer.GetOutputPort("desired_state"), run.composer_context
    plant, plant_context, arm = d.plant, run.plant_context, d.arm

    def in_diagram():
        for q in qs:
            plant.SetPositions(plant_context, arm, q)
            desired.Eval(sub)

    def moves():
        for q in qs:
            plant.SetPositions(plant_context, arm, q)

    return in_diagram, moves


def _update_and_floor(scale: Scale, on: WalkoutConfig) -> tuple[list[float], ...]:
    """Per-update µs of pos ◁ rot inside the walkout diagram, the same update outside it
    (the kinematic walkouts' loop), the control plant's pose and Jacobian alone, and the
    update of pos ◁ rot ◁ clearance (clearance on top; Python controllers and the
    signed-distance witnesses) inside its walkout diagram, by repetition (interleaved, so
    all four see the same load), at random configurations, the target at one goal."""
    from pydrake.multibody.tree import JacobianWrtVariable

    from ccb.clearance import ClearanceController

    worker = WalkoutWorker(on)
    kin, X_GF = worker.kinematics, worker.X_GF
    composition = Composition.parse("pos ◁ rot")
    controllers = [worker.controllers[n] for n in composition.priority]
    rng = np.random.default_rng(0)
    q_goal = rng.uniform(kin.q_lo, kin.q_hi)
    goals = worker.goals(q_goal, q_goal)
    goal_values = [goals[n] for n in composition.priority]
    composer = Composer(kin.q_lo, kin.q_hi, kin.v_max, worker.config.settings)
    qs = rng.uniform(kin.q_lo, kin.q_hi, (scale.configurations, kin.num_joints))
    in_diagram, moves = _in_diagram(worker, composition, q_goal, qs)
    guarded = WalkoutWorker(
        on, controllers={"pos": worker.controllers["pos"], "rot": worker.controllers["rot"],
                         "clearance": ClearanceController()},
    )  # fmt: skip
    with_clearance, moves_clearance = _in_diagram(
        guarded, Composition.parse("pos ◁ rot ◁ clearance"), q_goal, qs
    )

    compiled = CompiledUpdate(composer, controllers, kin.chain)
    tasks, X_EF = compiled.pack(goal_values), X_GF.GetAsMatrix4()

    def bare():
        for q in qs:
            compiled.update(q, q, X_EF, tasks, Progress())

    control = kin.plant
    control_context = control.CreateDefaultContext()
    gripper, world = control.GetFrameByName(kin.arm.gripper), control.world_frame()
    index = [control.GetJointByName(n).position_start() for n in kin.arm.joints]
    full = np.tile(control.GetPositions(control_context), (len(qs), 1))
    full[:, index] = qs
    p_GF = X_GF.translation()

    def floor():
        for q in full:
            control.SetPositions(control_context, q)
            gripper.CalcPoseInWorld(control_context)
            control.CalcJacobianSpatialVelocity(
                control_context, JacobianWrtVariable.kV, gripper, p_GF, world, world
            )

    loops = (in_diagram, moves, bare, floor, with_clearance, moves_clearance)
    for loop in loops:  # warm up
        loop()
    times = [[timeit.timeit(f, number=1) / len(qs) * 1e6 for f in loops]
             for _ in range(scale.repeats)]  # fmt: skip
    return (
        [t[0] - t[1] for t in times], [t[2] for t in times], [t[3] for t in times],
        [t[4] - t[5] for t in times],
    )  # fmt: skip


def _plant_step_us(scale: Scale, on: WalkoutConfig) -> dict:
    """µs per step of the walkout plant alone (a composition's reduced plant in a Simulator,
    its desired state fixed where the arm is: holding still, the target at its goal)."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from .walkout import _build_plant

    worker = WalkoutWorker(on)
    q, _, X_WT = worker.sample(np.random.default_rng(0))
    builder = DiagramBuilder()
    plant, _, (arm, *_) = _build_plant(builder, worker.config, worker.task, True, X_WT)
    desired = builder.ExportInput(plant.get_desired_state_input_port(arm), "desired_state")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    diagram.get_input_port(desired).FixValue(context, np.r_[q, np.zeros(len(q))])
    plant_context = plant.GetMyMutableContextFromRoot(context)
    simulator = Simulator(diagram, context)
    samples = []
    for _ in range(scale.repeats):
        context.SetTime(0.0)
        plant.SetPositions(plant_context, arm, q)
        plant.SetVelocities(plant_context, arm, np.zeros(len(q)))
        simulator.Initialize()
        started = time.perf_counter()
        simulator.AdvanceTo(scale.plant_steps * worker.config.time_step)
        samples.append((time.perf_counter() - started) / scale.plant_steps * 1e6)
    return stats(samples)


def _fidelity(scale: Scale, on: WalkoutConfig) -> dict:
    """The default walkout plant against the station's step (`ccb.diagrams.fidelity`'s
    reference), from the same paired starts, per action and start distribution."""
    out = {"time_step": on.time_step, "reference_time_step": study.REFERENCE_TIME_STEP}
    for action, furniture in ACTIONS.items():
        out[action] = {}
        for starts in STARTS:
            config = replace(on, furniture=furniture, action=action, starts=starts)
            reference = WalkoutWorker(replace(config, time_step=study.REFERENCE_TIME_STEP))
            k = len(reference.basis.action_space(action))
            pairs = scale.fidelity_walkouts * min(k, scale.compositions or k)
            pair_starts = study.paired_starts(reference, pairs, 0)
            ref_outcomes, ref_paths, _ = study.walk(reference, pair_starts)
            outcomes, paths, _ = study.walk(WalkoutWorker(config), pair_starts)
            figure = study.compare((ref_outcomes, ref_paths), (outcomes, paths))
            out[action][starts] = {k: figure[k] for k in FIDELITY_KEYS}
    return out


def _adaptive(scale: Scale, on: WalkoutConfig, workers: int) -> dict:
    """Adaptive estimates (``ccb estimate --adaptive``, kinematic walkouts) from seeds 1 to
    `scale.adaptive_seeds`, against the fixed table of `scale.adaptive_walkouts` walkouts per
    composition from seed 0: the fraction of the fixed walkouts each used, and how often
    its choice is ε-best in the fixed table (its P̂ there within ε of the best's)."""
    n = scale.adaptive_walkouts
    settings = Adaptive(max_walkouts=n, first=min(DEFAULT_FIRST, n), batch=min(DEFAULT_BATCH, n))
    out = {"fidelity": "kinematic", "epsilon": settings.epsilon, "confidence": settings.confidence,
           "seeds": scale.adaptive_seeds}  # fmt: skip
    for action, furniture in ACTIONS.items():
        config = replace(on, furniture=furniture, action=action, fidelity="kinematic")
        labels = [c.label for c in default_basis().action_space(action)]
        fixed = _mean_scores(run_walkouts(config, labels, n, 0, workers=workers, progress=False))
        used, same, stops = [], [], Counter()
        for seed in range(1, scale.adaptive_seeds + 1):
            results, record = run_adaptive(
                config, labels, seed, settings, workers=workers, progress=False
            )
            scores = _mean_scores(results)
            choice = max(scores, key=scores.get)
            used.append(record.walkouts / (n * len(labels)))
            same.append(fixed[choice] >= max(fixed.values()) - settings.epsilon)
            stops[record.stopped] += 1
        out[action] = {
            "fixed_walkouts": n * len(labels),
            "walkouts_used": stats(used),
            "same_decision": sum(same) / len(same),
            "stopped": dict(stops),
        }
    return out


def _mean_scores(results) -> dict[str, float]:
    """Each composition's mean Eq. 1 score (its P̂) over `results`."""
    scores: dict[str, list[float]] = {}
    for r in results:
        scores.setdefault(r.composition_label, []).append(r.score)
    return {label: float(np.mean(v)) for label, v in scores.items()}


def _planning(scale: Scale) -> dict:
    from ccb.models.furniture import load_furniture
    from ccb.pddl import generated_table, plan

    out = {}
    for which in PLANS:
        spec = generated_table(which) if isinstance(which, int) else load_furniture(which)
        out[spec.name] = stats(plan(spec).planning_s for _ in range(scale.repeats))
    return out


def _selection_us(scale: Scale, on: WalkoutConfig) -> dict:
    table = load_estimates(default_basis(), ["insert"], robot=on.robot_arm)["insert"]
    number = 1000
    times = timeit.repeat(table.best, number=number, repeat=scale.repeats)
    return stats(t / number * 1e6 for t in times)


def _assembly(scale: Scale, on: WalkoutConfig, robot, arm) -> tuple[dict, dict]:
    from .assembly import run_trial
    from .scenario import load_scenario

    basis = default_basis()
    estimates = load_estimates(basis, list(ACTIONS), robot=on.robot_arm)
    wall, factor = {}, {}
    for furniture in ASSEMBLIES:
        wall[furniture] = factor[furniture] = None
        if furniture in scale.assemblies:
            scenario = load_scenario(furniture=furniture, seed=0, robot=robot, arm=arm)
            row = run_trial(scenario, estimates, basis)
            wall[furniture] = stats([row["execution_s"]])
            factor[furniture] = stats([row["sim_s"] / row["execution_s"]])
    return wall, factor


PHASES = 11  # the bar's: 4 walkout runs (fidelity x workers), then 7 single figures


def run_bench(
    quick: bool = True,
    scale: Scale | None = None,
    seed: int = 0,
    robot: str | None = None,
    arm: str | None = None,
    progress: bool = True,
) -> dict:
    """Every figure of the bench (see the module docstring), as a JSON-ready dict, on
    `robot` (a shipped robot's name or a description's YAML path; None is Baxter) and its
    `arm` (None: its first), with that arm's shipped estimates for selection and assembly.
    `progress`: a bar on stderr, one step per phase, naming the phase under way."""
    on = WalkoutConfig(robot=DEFAULT_ROBOT if robot is None else robot, arm=arm or "").validate()
    scale = scale or (QUICK if quick else FULL)
    cores = os.cpu_count() or 1
    rates = {f: {"workers_1": [], "workers_all": []} for f in ("dynamic", "kinematic")}
    startup = {f: {} for f in rates}
    montecarlo, agreement = [], []
    bar = tqdm(total=PHASES, desc="bench", unit="phase", disable=not progress, dynamic_ncols=True)

    def phase(name: str, run, *args):
        bar.set_postfix_str(name)
        out = run(*args)
        bar.update(1)
        return out

    def walkouts(fidelity: str, key: str, workers: int) -> None:
        startup[fidelity][key] = _startup_s(fidelity, workers, scale, seed + 1, on)
        for _ in range(scale.repeats):
            rate, results = _walkout_rate(fidelity, workers, scale, seed, on)
            rates[fidelity][key].append(rate)
            if fidelity == "dynamic" and key == "workers_1":
                mc_rate, phis = _montecarlo_rate(scale, seed, on)
                montecarlo.append(mc_rate)
                agreement.append(_agreement(results, phis))

    with bar:
        for fidelity in rates:
            for key, workers in (("workers_1", 1), ("workers_all", cores)):
                extra = " and MonteCarloSimulation" if (fidelity, workers) == ("dynamic", 1) else ""
                name = f"{fidelity} walkouts, {workers} worker{'s' * (workers > 1)}{extra}"
                phase(name, walkouts, fidelity, key, workers)
        adaptive = phase("adaptive estimates", _adaptive, scale, on, cores)
        runner.shutdown_pools()  # the bench's pool processes hold memory the rest does not need
        update, bare, floor, guarded = phase("update and floor", _update_and_floor, scale, on)
        plant_step = phase("plant step", _plant_step_us, scale, on)
        fidelity_figure = phase("walkout fidelity", _fidelity, scale, on)
        planning = phase("planning", _planning, scale)
        selection = phase("selection", _selection_us, scale, on)
        wall, factor = phase("assembly", _assembly, scale, on, robot, arm)
    dynamic = rates["dynamic"]
    return {
        "machine": {
            "cpu_count": cores,
            "python": platform.python_version(),
            "drake": metadata.version("drake"),
            "glibc_tunables": os.environ.get("GLIBC_TUNABLES"),  # malloc (ccb.malloc)
        },
        "robot": {"arm": on.robot_arm, "sha256": on.robot.fingerprint},
        "quick": quick,
        "scale": {k: v for k, v in scale.__dict__.items()},
        "walkouts_per_s": {f: {k: stats(v) for k, v in r.items()} for f, r in rates.items()},
        "startup_s": startup,
        "montecarlo_per_s": {"workers_1": stats(montecarlo), "workers_all": stats(montecarlo)},
        "montecarlo_parallel": False,
        "montecarlo_agreement": min(agreement),
        "ratio_vs_montecarlo": {
            k: stats(a / b for a, b in zip(dynamic[k], montecarlo, strict=True)) for k in dynamic
        },
        "update_us": stats(update),
        "update_bare_us": stats(bare),
        "floor_us": stats(floor),
        "update_over_floor": stats(u / f for u, f in zip(update, floor, strict=True)),
        "update_clearance_us": stats(guarded),
        "clearance_over_update": stats(g / u for g, u in zip(guarded, update, strict=True)),
        "plant_step_us": plant_step,
        "fidelity": fidelity_figure,
        "adaptive": adaptive,
        "planning_s": planning,
        "selection_us": selection,
        "assembly_wall_s": wall,
        "real_time_factor": factor,
    }


def summary(report: dict) -> list[str]:
    """One line per figure: the median, and min..max over the repeats."""

    def fmt(s, unit="", digits=3):
        if s is None:
            return "not run"
        g = f"{{:.{digits}g}}"
        return f"{g.format(s['median'])}{unit} ({g.format(s['min'])}..{g.format(s['max'])})"

    w, r = report["walkouts_per_s"], report["ratio_vs_montecarlo"]
    m, cores = report["montecarlo_per_s"], report["machine"]["cpu_count"]
    st = report["startup_s"]
    lines = [
        f"robot: {report['robot']['arm']}",
        f"walkouts/s dynamic: {fmt(w['dynamic']['workers_1'])} with 1 worker, "
        f"{fmt(w['dynamic']['workers_all'])} with {cores}",
        f"walkouts/s kinematic: {fmt(w['kinematic']['workers_1'])} with 1 worker, "
        f"{fmt(w['kinematic']['workers_all'])} with {cores}",
        "startup (cold, s): "
        + ", ".join(f"{f} {v['workers_1']:.1f} / {v['workers_all']:.1f}" for f, v in st.items())
        + f" with 1 / {cores} workers",
        f"MonteCarloSimulation (serial): {fmt(m['workers_1'])} walkouts/s, agreement "
        f"{report['montecarlo_agreement']:.2f}; ccb ×{fmt(r['workers_1'])} with 1 worker, "
        f"×{fmt(r['workers_all'])} with {cores}",
        f"update: {fmt(report['update_us'], ' µs')} in the diagram, "
        f"{fmt(report['update_bare_us'], ' µs')} bare; floor {fmt(report['floor_us'], ' µs')}; "
        f"×{fmt(report['update_over_floor'])}; with clearance on top "
        f"{fmt(report['update_clearance_us'], ' µs')} (×{fmt(report['clearance_over_update'])})",
        f"plant step: {fmt(report['plant_step_us'], ' µs')}",
        *(
            f"walkout dt {fid['time_step']} s against {fid['reference_time_step']} s, {action}, "
            f"{starts} starts: path error {f['path_error_rad']['median']:.3g} rad (median), "
            f"same outcome {f['same_outcome']:.2f}, met {f['met']:.2f} against "
            f"{f['met_reference']:.2f}"
            for fid in [report["fidelity"]]
            for action in ACTIONS
            for starts, f in fid[action].items()
        ),
        *(
            f"adaptive {action} (kinematic, {a['seeds']} seeds): used "
            f"{fmt(a[action]['walkouts_used'])} of {a[action]['fixed_walkouts']} walkouts, "
            f"same decision {a[action]['same_decision']:.2f}"
            for a in [report["adaptive"]]
            for action in ACTIONS
        ),
        "planning: " + ", ".join(f"{k} {fmt(v, ' s')}" for k, v in report["planning_s"].items()),
        f"selection: {fmt(report['selection_us'], ' µs')}",
    ]
    for furniture, wall in report["assembly_wall_s"].items():
        factor = report["real_time_factor"][furniture]
        measured = f"{fmt(wall, ' s')} wall, real-time factor {fmt(factor)}"
        lines.append(f"assembly {furniture}: {measured if wall else 'not run'}")
    return lines
