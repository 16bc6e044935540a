"""The randomised robustness matrix: stock MuJoCo plants the controller is not told of.

Every seed draws one plant (:func:`draw_plant`, deterministic in the seed) around the
default scene; the controller keeps the *nominal* scene config (its contact model,
stiffness, friction and servo assumptions unchanged). Ranges (:data:`RANGES`):

- normal contact stiffness ``k_n × s``, ``s`` log-uniform in [0.2, 20], applied through
  the calibrated direct ``solref`` of :func:`wamqp.sim.mujoco_scene.build_model`, with
  the ``solimp`` impedance ``d`` uniform in [0.85, 0.95];
- friction ``μ`` uniform in [0.3, 0.8] (stock MuJoCo friction: no skins, a sticking
  contact is tangentially as stiff as the servo chain behind it);
- servo gains ``k_p × g_p``, ``k_d × g_d``, each log-uniform in [0.5, 2] (independent);
- actuator lag: a dead time of the velocity command uniform in [0, 50] ms, in series
  with the servo's 20 ms first-order ramp (``MujocoPlant(command_delay_s=…)``);
- joint-position noise σ uniform in [0, 1] mrad.

Goals (on the nominal scene): the squeeze (joint goal), ±2 cm along the free direction,
a 50 mrad pure rotation. Each goal runs with the QP controller *sensed* (forces and
object pose published) and *blind* (only ``q``, ``q̇`` and efforts), and with the
naive field (sensed) as the baseline; the QP controller runs both modes again with the
*robust profile* (:data:`PROFILES`: ``config/robust.toml``, controller keys only — the
plant stays the scene's).

The service aborts a goal whose normal force — measured, or the controller's estimate
when none is measured — exceeds ``force_abort_factor × f_max``
(:class:`wamqp.service.daemon.DaemonOptions`, ``path_tolerance_violated``); the matrix
applies the same rule tick by tick, and a run so aborted ends there.

Targets per run (:class:`MatrixResult`): the largest true normal force ≤ 1.1 f_max and
no contact touching at t = 0 opens (≥ 95 % of runs); a squeeze never ends
``grasp_lost`` nor by the force abort; reaches succeed (≥ 90 % sensed, ≥ 80 % blind);
every run ends in a terminal state (not at the time limit).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wamqp.config import (
    MujocoConfig,
    SceneConfig,
    default_config_path,
    load_config,
    read_toml,
    with_section_keys,
)
from wamqp.control.types import RobotState
from wamqp.exceptions import ConfigError
from wamqp.experiments.cases import METHODS, Case, goal_label, make_goal
from wamqp.experiments.report import _f, _table
from wamqp.experiments.runner import Result, run_cases, summarize
from wamqp.sim.runlog import RunLog

#: Seed of the matrix's draws (a run's plant is ``default_rng([MATRIX_SEED, seed])``).
MATRIX_SEED = 20261216

#: Parameter → (low, high, "log" | "lin"): the randomiser's ranges.
RANGES: dict[str, tuple[float, float, str]] = {
    "stiffness_scale": (0.2, 20.0, "log"),
    "contact_impedance": (0.85, 0.95, "lin"),
    "friction_mu": (0.3, 0.8, "lin"),
    "kp_scale": (0.5, 2.0, "log"),
    "kd_scale": (0.5, 2.0, "log"),
    "command_delay_s": (0.0, 0.05, "lin"),
    "joint_noise_rad": (0.0, 1e-3, "lin"),
}

#: The matrix's goals (:func:`wamqp.experiments.cases.make_goal` specs).
GOALS: tuple[str, ...] = ("squeeze", "reach:0.02", "reach:-0.02", "pose:0:0:0.05")
#: Controller profiles (:func:`profile_config_path`): a config file beside the default
#: scene whose controller keys replace the scene's (``""``: the scene's own).
PROFILES: dict[str, str] = {"robust": "robust.toml"}
#: (method, mode, profile) per goal and seed: the QP controller sensed and blind, the
#: naive field, and the QP controller with the robust profile sensed and blind.
RUNS: tuple[tuple[str, str, str], ...] = (
    ("qp", "sensed", ""), ("qp", "blind", ""), ("naive", "sensed", ""),
    ("qp", "sensed", "robust"), ("qp", "blind", "robust"))
#: The envelope plot's colour of each row of :data:`RUNS`, in the order it draws them.
RUN_COLOURS: dict[tuple[str, str, str], str] = {
    ("naive", "sensed", ""): "tab:orange", ("qp", "sensed", ""): "tab:blue",
    ("qp", "blind", ""): "tab:purple", ("qp", "sensed", "robust"): "tab:cyan",
    ("qp", "blind", "robust"): "tab:brown"}
MODES: tuple[str, ...] = ("sensed", "blind")

#: Target: the largest normal force over ``FORCE_TARGET_FACTOR × f_max`` fails a run.
FORCE_TARGET_FACTOR = 1.1
#: Envelope samples: every this many controller ticks.
ENVELOPE_STRIDE = 5
#: Outcomes that end a goal (anything else ran into the time limit).
TERMINAL_OUTCOMES = frozenset({"succeeded", "jam_avoided_no_progress", "grasp_lost",
                               "path_tolerance_violated"})


@dataclass(frozen=True)
class PlantDraw:
    """One randomised plant (fields as in :data:`RANGES`, units in the names)."""

    seed: int
    stiffness_scale: float
    contact_impedance: float
    friction_mu: float
    kp_scale: float
    kd_scale: float
    command_delay_s: float
    joint_noise_rad: float

    def label(self) -> str:
        return (f"k×{self.stiffness_scale:.2f}, d {self.contact_impedance:.3f}, "
                f"μ {self.friction_mu:.2f}, kp×{self.kp_scale:.2f}, kd×{self.kd_scale:.2f}, "
                f"lag {1000 * self.command_delay_s:.0f} ms, "
                f"noise {1000 * self.joint_noise_rad:.2f} mrad")


def draw_plant(seed: int) -> PlantDraw:
    """The plant of ``seed``: each parameter drawn in its :data:`RANGES` range
    (uniform, or uniform in the logarithm), from ``default_rng([MATRIX_SEED, seed])``."""
    rng = np.random.default_rng([MATRIX_SEED, seed])
    values: dict[str, float] = {}
    for name, (lo, hi, kind) in RANGES.items():
        u = float(rng.uniform())
        values[name] = (math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo)))
                        if kind == "log" else lo + u * (hi - lo))
    return PlantDraw(seed=seed, **values)


@dataclass(frozen=True)
class MatrixCase:
    """One run of the matrix (picklable: it crosses into the workers)."""

    draw: PlantDraw
    goal: str
    method: str  #: ``qp`` or ``naive`` (:data:`wamqp.experiments.cases.METHODS`)
    mode: str  #: ``sensed`` or ``blind``
    duration_s: float = 5.0
    plant: str = "mujoco"  #: stock MuJoCo (the runner schedules by it)
    profile: str = ""  #: the controller's profile (:data:`PROFILES`; "": the scene's)

    @property
    def key(self) -> str:
        tail = f"/{self.profile}" if self.profile else ""
        return f"matrix/{self.draw.seed}/{self.goal}/{self.method}/{self.mode}{tail}"

    @property
    def run(self) -> tuple[str, str, str]:
        """Its row of :data:`RUNS`."""
        return self.method, self.mode, self.profile


def matrix_cases(seeds: int | Sequence[int], *, duration_s: float = 5.0,
                 goals: Sequence[str] = GOALS,
                 runs: Sequence[tuple[str, str, str]] = RUNS) -> list[MatrixCase]:
    """Every (seed, goal, run) of the matrix; ``seeds``: a count (0 … n−1) or a list."""
    ids = range(seeds) if isinstance(seeds, int) else seeds
    return [MatrixCase(draw_plant(s), g, m, mode, duration_s=duration_s, profile=profile)
            for s in ids for g in goals for m, mode, profile in runs]


def profile_config_path(profile: str) -> Path:
    """The config file of a controller profile (:data:`PROFILES`), beside the default
    scene; :class:`~wamqp.exceptions.ConfigError` for an unknown name."""
    if profile not in PROFILES:
        raise ConfigError(f"unknown profile {profile!r} (known: {', '.join(PROFILES)})",
                          field="profile")
    return Path(default_config_path()).parent / PROFILES[profile]


def profile_config(scene: SceneConfig, profile: str) -> SceneConfig:
    """``scene`` with the keys the profile's file sets itself (not those it inherits
    through ``extends``) in place of the scene's, so a profile tunes any scene's
    controller without bringing another robot along."""
    raw = read_toml(profile_config_path(profile))
    raw.pop("extends", None)
    for section, keys in raw.items():
        if not isinstance(keys, dict):
            raise ConfigError(f"profile {profile!r}: not a table", field=section)
        scene = with_section_keys(scene, section, **keys)
    return scene


def plant_config(nominal: SceneConfig, draw: PlantDraw, *, blind: bool) -> SceneConfig:
    """The plant's scene config: ``nominal`` with the draw's friction, stiffness scale
    and noise, and the publish flags of the mode (the controller never sees it)."""
    cfg = with_section_keys(nominal, "sim", stiffness_scale=draw.stiffness_scale,
                            joint_noise_rad=draw.joint_noise_rad, seed=draw.seed,
                            publish_forces=not blind, publish_object=not blind)
    return with_section_keys(cfg, "contacts", friction_mu=draw.friction_mu)


def make_matrix_plant(nominal: SceneConfig, draw: PlantDraw, *, blind: bool) -> Any:
    """A fresh stock-MuJoCo plant of ``draw`` (no skins)."""
    from wamqp.sim.mujoco_plant import MujocoPlant
    from wamqp.sim.mujoco_scene import default_servo_gains

    cfg = plant_config(nominal, draw, blind=blind)
    base = getattr(nominal, "mujoco", None)
    params = MujocoConfig() if base is None else MujocoConfig.model_validate(base.model_dump())
    params = params.model_copy(update={"contact_impedance": draw.contact_impedance})
    kp, kd = default_servo_gains(cfg, params)
    return MujocoPlant(cfg, params=params, kp=kp * draw.kp_scale, kd=kd * draw.kd_scale,
                       command_delay_s=draw.command_delay_s)


def force_abort_factor() -> float:
    """The service's force abort as a multiple of ``f_max`` (the daemon's default)."""
    from wamqp.service.daemon import DaemonOptions

    return DaemonOptions().force_abort_factor


def force_abort_limit_n(cfg: SceneConfig) -> float:
    """The service's force abort [N]: :func:`force_abort_factor` × ``f_max``."""
    return force_abort_factor() * cfg.grasp.force_max_n


class ForceWatch:
    """The controller, with the normal force the service would check recorded per tick:
    the measured one, else the controller's estimate (``GoalLifecycle._force_exceeded``);
    every state is also handed to ``observe`` (if given) before the tick."""

    def __init__(self, controller: Any,
                 observe: Callable[[RobotState], None] | None = None) -> None:
        self._controller = controller
        self._observe = observe
        self.watched_n: list[float] = []

    def step(self, state: RobotState) -> Any:
        if self._observe is not None:
            self._observe(state)
        cmd = self._controller.step(state)
        measured = (state.contact_forces_n if state.contact_forces_n is not None
                    else cmd.diagnostics.forces_n)
        f = np.asarray(measured, float)
        self.watched_n.append(float(np.max(f[:, 0])) if f.size else 0.0)
        return cmd

    def __getattr__(self, name: str) -> Any:
        return getattr(self._controller, name)


def apply_force_abort(log: RunLog, watched_n: Sequence[float], limit_n: float
                      ) -> tuple[RunLog, float]:
    """``log`` cut at the first tick whose watched force exceeds ``limit_n`` [N], with
    outcome ``path_tolerance_violated``, and that tick's time [s] (NaN: no abort)."""
    over = np.flatnonzero(np.asarray(watched_n[:len(log.t_s)]) > limit_n)
    if not over.size:
        return log, float("nan")
    n = int(over[0]) + 1
    cut = dataclasses.replace(log, outcome="path_tolerance_violated",
                              **{k: getattr(log, k)[:n] for k in RunLog.PER_TICK})
    return cut, float(log.t_s[n - 1])


@dataclass
class MatrixResult:
    """One run's metrics (:class:`~wamqp.experiments.runner.Result`, true plant state)
    with the matrix's verdicts and a thinned force envelope for the plot."""

    case: MatrixCase
    result: Result
    force_max_n: float  #: the scene's f_max [N]
    abort_time_s: float = float("nan")  #: when the force abort ended the run [s]
    watched_peak_n: float = 0.0  #: the largest force the service checked [N]
    envelope_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    envelope_max_n: np.ndarray = field(default_factory=lambda: np.zeros(0))  #: true max f_n

    @property
    def outcome(self) -> str:
        return self.result.outcome

    @property
    def forced(self) -> bool:
        """Ended by the force abort."""
        return self.outcome == "path_tolerance_violated"

    @property
    def terminal(self) -> bool:
        return self.outcome in TERMINAL_OUTCOMES

    @property
    def force_ok(self) -> bool:
        """The largest true normal force ≤ 1.1 f_max."""
        return self.result.max_normal_force_n <= FORCE_TARGET_FACTOR * self.force_max_n

    @property
    def contact_kept(self) -> bool:
        """No link touching at t = 0 lost its contact."""
        return self.result.min_normal_force_n > 0.0

    @property
    def goal_ok(self) -> bool:
        """The goal's own target: a squeeze ends neither ``grasp_lost`` nor forced; an
        object goal succeeds."""
        if self.case.goal == "squeeze":
            return self.terminal and self.outcome not in ("grasp_lost", "path_tolerance_violated")
        return self.outcome == "succeeded"

    @property
    def passed(self) -> bool:
        return self.force_ok and self.contact_kept and self.goal_ok and self.terminal


def run_matrix_case(case: MatrixCase, config_path: str | None = None, *,
                    nominal: SceneConfig | None = None) -> MatrixResult:
    """Run one matrix case (module docstring) on the scene at ``config_path`` (or the
    already loaded ``nominal`` config, e.g. a variant of a key)."""
    from wamqp.control.controller import Controller
    from wamqp.model.robot import load_robot
    from wamqp.sim.rollout import rollout

    t0 = time.perf_counter()
    if nominal is None:
        nominal = load_config(config_path or default_config_path())
    # the plant is the scene's; a profile changes only what the controller assumes
    ctrl_cfg = profile_config(nominal, case.profile) if case.profile else nominal
    robot = load_robot(nominal)
    goal = make_goal(nominal, case.goal, robot)
    plant = make_matrix_plant(nominal, case.draw, blind=case.mode == "blind")
    field_name, use_qp = METHODS[case.method]
    watch = ForceWatch(Controller(ctrl_cfg, robot=robot, field=field_name))
    watch.set_goal(goal)
    log = rollout(watch, plant, case.duration_s, use_qp=use_qp)  # type: ignore[arg-type]
    log, abort_t = apply_force_abort(log, watch.watched_n, force_abort_limit_n(nominal))
    row = Case("matrix", "mujoco", case.goal, case.method, f"{case.draw.seed}:{case.mode}",
               duration_s=case.duration_s)
    res = summarize(row, log, goal_q=goal.q_rad, goal_pose=goal.object_pose,
                    wall_s=time.perf_counter() - t0)
    fn = np.asarray(log.forces_n)[:, :, 0]
    return MatrixResult(
        case=case, result=res, force_max_n=nominal.grasp.force_max_n, abort_time_s=abort_t,
        watched_peak_n=float(max(watch.watched_n[:len(log.t_s)], default=0.0)),
        envelope_t_s=np.asarray(log.t_s)[::ENVELOPE_STRIDE],
        envelope_max_n=fn.max(axis=1)[::ENVELOPE_STRIDE],
    )


def run_matrix(cases: Sequence[MatrixCase], *, workers: int | None = None,
               config_path: str | None = None,
               progress: Callable[[MatrixResult], None] | None = None) -> list[MatrixResult]:
    """Run the matrix on ``workers`` processes (default ≤ 2), results in case order."""
    return run_cases(cases, workers=workers, config_path=config_path, progress=progress,
                     run=run_matrix_case)


# ---------------------------------------------------------------------- report

def _pct(k: int, n: int) -> str:
    return f"{100.0 * k / n:.0f} % ({k}/{n})" if n else "–"


def _group_label(method: str, mode: str, profile: str = "") -> str:
    if method == "naive":
        return "naive field"
    return f"QP, {profile} profile, {mode}" if profile else f"QP controller, {mode}"


def summary_table(results: Sequence[MatrixResult]) -> str:
    """Targets per run of :data:`RUNS`: the share of runs meeting each."""
    rows = []
    for run in RUNS:
        rs = [r for r in results if r.case.run == run]
        if not rs:
            continue
        sq = [r for r in rs if r.case.goal == "squeeze"]
        reach = [r for r in rs if r.case.goal != "squeeze"]
        peaks = np.array([r.result.max_normal_force_n for r in rs])
        rows.append([
            _group_label(*run), str(len(rs)),
            _pct(sum(r.force_ok for r in rs), len(rs)),
            _pct(sum(r.contact_kept for r in rs), len(rs)),
            _pct(sum(r.force_ok and r.contact_kept for r in rs), len(rs)),
            _pct(sum(r.goal_ok for r in sq), len(sq)),
            _pct(sum(r.goal_ok for r in reach), len(reach)),
            _pct(sum(r.terminal for r in rs), len(rs)),
            f"{np.median(peaks):.1f} / {peaks.max():.1f}",
        ])
    return _table(["runs", "n", "max f_n ≤ 1.1 f_max", "no contact opens", "both (≥ 95 %)",
                   "squeeze: no grasp_lost, not forced", "reaches succeed (≥ 90/80 %)",
                   "terminal", "peak f_n median / max [N]"], rows)


def outcome_table(results: Sequence[MatrixResult]) -> str:
    """Outcome counts per goal and run of :data:`RUNS`."""
    outcomes = sorted({r.outcome for r in results})
    rows = []
    for goal in dict.fromkeys(r.case.goal for r in results):
        for run in RUNS:
            rs = [r for r in results if r.case.goal == goal and r.case.run == run]
            if rs:
                rows.append([goal_label(goal), _group_label(*run)]
                            + [str(sum(r.outcome == o for r in rs)) for o in outcomes])
    return _table(["goal", "runs", *[f"`{o}`" for o in outcomes]], rows)


def runs_table(results: Sequence[MatrixResult]) -> str:
    """Every run: its plant, outcome and forces; ✗ marks a missed target."""
    rows = []
    for r in results:
        res = r.result
        misses = [name for name, ok in (("force", r.force_ok), ("contact", r.contact_kept),
                                        ("goal", r.goal_ok), ("terminal", r.terminal)) if not ok]
        rows.append([
            str(r.case.draw.seed), goal_label(r.case.goal),
            _group_label(*r.case.run), f"`{r.outcome}`",
            _f(res.end_time_s, ".2f"), _f(res.max_normal_force_n), _f(r.watched_peak_n),
            _f(res.min_normal_force_n, ".2f"),
            "✓" if not misses else "✗ " + ", ".join(misses),
        ])
    return _table(["seed", "goal", "runs", "outcome", "end [s]", "max f_n [N]",
                   "checked peak [N]", "min f_n [N]", "targets"], rows)


def draws_table(results: Sequence[MatrixResult]) -> str:
    """The plant of every seed."""
    draws = {r.case.draw.seed: r.case.draw for r in results}
    rows = [[str(s), f"{d.stiffness_scale:.2f}", f"{d.contact_impedance:.3f}",
             f"{d.friction_mu:.2f}", f"{d.kp_scale:.2f}", f"{d.kd_scale:.2f}",
             f"{1000 * d.command_delay_s:.1f}", f"{1000 * d.joint_noise_rad:.2f}"]
            for s, d in sorted(draws.items())]
    return _table(["seed", "stiffness ×", "solimp d", "μ", "k_p ×", "k_d ×", "lag [ms]",
                   "noise σ [mrad]"], rows)


def matrix_markdown(results: Sequence[MatrixResult], cfg: SceneConfig, *, command: str,
                    figure: str | None = None, notes: str = "") -> str:
    """The matrix's section of ``docs/results.md``."""
    seeds = sorted({r.case.draw.seed for r in results})
    f_max = cfg.grasp.force_max_n
    ranges = ", ".join(f"{k} {lo:g}–{hi:g}{' (log)' if kind == 'log' else ''}"
                       for k, (lo, hi, kind) in RANGES.items())
    durations = sorted({r.case.duration_s for r in results})
    parts = [
        "## Robustness matrix (stock MuJoCo, randomised plants)", "",
        f"`{command}`: {len(seeds)} seeds × {len(GOALS)} goals × "
        f"({', '.join(_group_label(*run) for run in RUNS)}), {len(results)} runs of at "
        f"most {', '.join(f'{d:g}' for d in durations)}"
        " s simulated; module `wamqp.experiments.robustness` (the draw of a seed is "
        f"deterministic: `draw_plant(seed)`). Ranges: {ranges}. Stock MuJoCo friction (no "
        "skins); the controller keeps the nominal config (the robust profile: "
        "`config/robust.toml`, the same for every plant). *Sensed*: forces and object "
        "pose published; *blind*: q, q̇ and efforts only. As in the service, a run whose "
        "measured (blind: estimated) normal force exceeds "
        f"{force_abort_limit_n(cfg):g} N ({force_abort_factor():g} f_max) is aborted "
        f"`path_tolerance_violated`. Targets: max f_n ≤ {FORCE_TARGET_FACTOR * f_max:g} N "
        "and no contact touching at t = 0 opens in ≥ 95 % of runs; no squeeze "
        "`grasp_lost` or forced; reaches succeed in ≥ 90 % (sensed) / ≥ 80 % (blind); "
        "every run terminal (a run at the time limit is not).", "",
        summary_table(results), "",
        outcome_table(results), "",
    ]
    if figure:
        parts += [f"![{figure}](figures/{figure})", ""]
    if notes:
        parts += [notes.rstrip(), ""]
    parts += ["<details><summary>Plants of the seeds</summary>", "", draws_table(results), "",
              "</details>", "", "<details><summary>Every run (failures included)</summary>",
              "", runs_table(results), "", "</details>", ""]
    return "\n".join(parts)


def plot_envelope(results: Sequence[MatrixResult], path: str | Path,
                  force_window: tuple[float, float]) -> Path | None:
    """Top row: the largest true normal force over time, every seed, per goal (naive
    field vs QP sensed vs QP blind); bottom row: each run's peak against the plant's
    stiffness scale."""
    import matplotlib.pyplot as plt

    from wamqp.experiments.plots import _save

    if not results:
        return None
    goals = list(dict.fromkeys(r.case.goal for r in results))
    f_lo, f_hi = force_window
    fig, axes = plt.subplots(2, len(goals), figsize=(3.6 * len(goals), 6.2), squeeze=False)
    abort_n = force_abort_factor() * f_hi
    top = abort_n * 1.15
    for j, goal in enumerate(goals):
        ax, sc = axes[0, j], axes[1, j]
        for a in (ax, sc):
            a.axhspan(f_lo, f_hi, color="tab:green", alpha=0.10)
            a.axhline(FORCE_TARGET_FACTOR * f_hi, color="k", linestyle="--", linewidth=0.7)
            a.axhline(abort_n, color="tab:red", linestyle=":", linewidth=0.7)
        for run, colour in RUN_COLOURS.items():  # the naive field first, beneath
            mode = run[1]
            rs = [r for r in results if r.case.goal == goal and r.case.run == run]
            for i, r in enumerate(rs):
                ax.plot(r.envelope_t_s, np.minimum(r.envelope_max_n, top), color=colour,
                        alpha=0.5, linewidth=0.8,
                        label=_group_label(*run) if i == 0 else None)
            sc.scatter([r.case.draw.stiffness_scale for r in rs],
                       [min(r.result.max_normal_force_n, top) for r in rs], s=9,
                       color=colour, alpha=0.8,
                       marker="o" if mode == "sensed" else "x")
        ax.set_title(goal_label(goal), fontsize=9)
        ax.set_ylim(0.0, top)
        ax.set_xlabel("t [s]", fontsize=8)
        sc.set_xscale("log")
        lo, hi, _ = RANGES["stiffness_scale"]
        sc.set_xlim(0.8 * lo, 1.25 * hi)
        sc.xaxis.set_minor_formatter(plt.NullFormatter())
        sc.set_ylim(0.0, top)
        sc.set_xlabel("plant stiffness / configured", fontsize=8)
        for a in (ax, sc):
            a.tick_params(labelsize=7)
            a.grid(alpha=0.3)
    axes[0, 0].set_ylabel("largest true f_n [N]", fontsize=8)
    axes[1, 0].set_ylabel("peak f_n of the run [N]", fontsize=8)
    for h in axes[0, 0].legend(fontsize=6, loc="upper left").get_lines():
        h.set_alpha(1.0)
    fig.suptitle("Force envelope across seeds (window shaded, dashed 1.1 f_max, dotted: "
                 "the force abort; clipped at the top)", fontsize=9)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.95))
    return _save(fig, path)
