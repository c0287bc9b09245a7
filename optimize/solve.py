"""Solve the gait optimization: options, staging, warm starts, the Solution.

``solve(SolveOptions(...))`` predicts one periodic gait cycle:

1. build the model (``crutchenv.load_model``) and its CasADi functions;
2. transcribe the problem (:class:`optimize.ocp.GaitProblem`);
3. cold start (no guess): the key-pose guess of :mod:`optimize.guess`, a
   feasibility stage (zero effort cost, a small control-rate term), then the
   full cost from its result;  warm start (a :class:`Solution` as guess): the
   guess interpolated in phase-normalized time onto the new mesh, then the full
   cost directly;
4. return a :class:`crutchenv.solution.Solution` whose ``success`` is True
   only if IPOPT reports ``Solve_Succeeded`` at the last stage.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass
from typing import Callable

import casadi as ca
import numpy as np

from crutchenv.body import RECORDED_FIELDS, Body
from crutchenv.model import load_model, model_parameters
from crutchenv.references import REFERENCE_SPEED
from crutchenv.solution import Solution, package_versions

from .dynamics import actuator_strengths, model_functions
from .guess import GuessVariant, key_pose_guess, node_times
from .ocp import Bounds, GaitProblem
from .phases import intervals_per_phase, sequence


@dataclass
class SolveOptions:
    """Everything that defines a predictive gait solve (all JSON-serializable).

    Model: ``body``, a :class:`crutchenv.Body` (SCI level or hip strengths, mass,
    height, crutch length; flat ground and the contact plugin, the only ground
    and contact the optimizer solves on).  Recorded flat: :meth:`to_dict` and
    :meth:`from_dict` use the Body's field names (``sci``, ``hip_strength``,
    ``mass``, ``height``, ``crutch_length``) beside the others, which is the
    solution file's ``options`` and a sweep spec's keys (:data:`OPTION_NAMES`).
    Problem: ``speed`` (m/s, mean forward speed; default the reference speed
    of the shipped gaits, ``crutchenv.references.REFERENCE_SPEED``), ``p`` (cost exponent: 2 effort,
    3 fatigue), ``nodes`` (mesh intervals over the cycle), ``method``
    ("trapezoidal" or "hermite-simpson"), ``phases`` ("swing-through" or "paper"),
    ``max_slide`` (m: planted contacts, each stance contact point stays within
    this distance of where it struck the ground; None lets the published
    friction law alone resist sliding, which lets a loaded point skate),
    ``max_slip`` (m/s, the largest horizontal speed of a contact point in stance;
    None, the default, sets no such bound),
    ``min_clearance`` (m: a swinging contact point clears the ground by at least
    this mid-swing, ``4 s (1 - s)`` of it at the place s = 0..1 in its swing
    phase; None, the default, asks only for height >= 0, as published),
    ``max_step`` (s, the longest mesh interval; None for no limit),
    ``activation_ceiling`` (a control reserve: every excitation and activation
    at most this, in (0, 1]; None: 1), ``max_cycle_time`` (s, the longest
    cycle: a cadence bound; None, the default, sets none).
    Solver: ``tol`` (IPOPT tolerance), ``max_iter`` (per stage), ``max_wall_time``
    (s per stage, None = unlimited), ``rate_weight``
    (control-rate term of the feasibility stage), ``final_rate_weight`` (of the
    full-cost stage; 0 gives the pure effort cost).
    """
    body: Body = Body()
    speed: float = REFERENCE_SPEED
    p: int = 2
    nodes: int = 100
    method: str = "trapezoidal"
    phases: str = "swing-through"
    max_slip: float | None = None
    max_slide: float | None = 0.005
    min_clearance: float | None = None
    max_step: float | None = 0.1
    activation_ceiling: float | None = None
    max_cycle_time: float | None = None
    tol: float = 1e-6
    max_iter: int = 3000
    max_wall_time: float | None = None
    rate_weight: float = 1e-3
    final_rate_weight: float = 1e-6

    def __post_init__(self):
        if not isinstance(self.body, Body):
            raise ValueError(f"body must be a crutchenv.Body, got {type(self.body).__name__} "
                             f"(SolveOptions.from_dict takes the flat names)")
        if self.body.ground is not None or self.body.contact != "plugin":
            raise ValueError("the optimizer solves on flat ground with the contact plugin: "
                             "give a Body with ground=None and contact='plugin'")
        if not (isinstance(self.speed, (int, float)) and math.isfinite(self.speed)
                and self.speed > 0):
            raise ValueError(f"speed must be a positive number (m/s), got {self.speed!r}")
        if self.p not in (2, 3):
            raise ValueError(f"p must be 2 (effort) or 3 (fatigue), got {self.p!r}")
        if not isinstance(self.nodes, int) or self.nodes < 8:
            raise ValueError(f"nodes must be an integer >= 8, got {self.nodes!r}")
        if self.tol <= 0 or self.max_iter < 1:
            raise ValueError("tol must be > 0 and max_iter >= 1")
        if self.max_slip is not None and not self.max_slip > 0:
            raise ValueError(f"max_slip must be > 0 (m/s) or None, got {self.max_slip!r}")
        if self.max_slide is not None and not self.max_slide > 0:
            raise ValueError(f"max_slide must be > 0 (m) or None, got {self.max_slide!r}")
        if self.min_clearance is not None and not 0 < self.min_clearance <= 0.2:
            raise ValueError(f"min_clearance must be in (0, 0.2] m or None, got "
                             f"{self.min_clearance!r}")
        if self.max_step is not None and not self.max_step > 0:
            raise ValueError(f"max_step must be > 0 (s) or None, got {self.max_step!r}")
        if self.activation_ceiling is not None and not 0 < self.activation_ceiling <= 1:
            raise ValueError(f"activation_ceiling must be in (0, 1] or None, got "
                             f"{self.activation_ceiling!r}")
        if self.max_cycle_time is not None and not self.max_cycle_time > 0:
            raise ValueError(f"max_cycle_time must be > 0 (s) or None, got "
                             f"{self.max_cycle_time!r}")
        if self.max_wall_time is not None and not self.max_wall_time > 0:
            raise ValueError(f"max_wall_time must be > 0 (s) or None, got {self.max_wall_time!r}")
        sequence(self.phases)

    def replace(self, **changes) -> "SolveOptions":
        """A copy with ``changes``: fields, or the Body's recorded fields
        (``replace(sci="high", speed=0.4)`` changes the body and the speed)."""
        body_changes = {k: changes.pop(k) for k in RECORDED_FIELDS if k in changes}
        if body_changes:
            changes["body"] = changes.get("body", self.body).replace(**body_changes)
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """The options flat (:data:`OPTION_NAMES`), plain JSON values."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "body"}
        return {**self.body.recorded(), **d}

    @classmethod
    def from_dict(cls, d: dict, strict: bool = False) -> "SolveOptions":
        """Options from their flat form (:meth:`to_dict`, a solution's ``options``);
        other keys are ignored, or with ``strict`` a ValueError names them."""
        unknown = set(d) - set(OPTION_NAMES)
        if strict and unknown:
            raise ValueError(f"unknown options {sorted(unknown)}; known: {OPTION_NAMES}")
        fields = {k: v for k, v in d.items() if k in OPTION_NAMES and k not in RECORDED_FIELDS}
        return cls(Body.from_recorded(d), **fields)


#: The flat names of the options (the body's recorded fields first).
OPTION_NAMES = RECORDED_FIELDS + tuple(f.name for f in dataclasses.fields(SolveOptions)
                                       if f.name != "body")


# IPOPT options of every warm start.  CasADi passes lam_x0 as bound multipliers
# zL = max(0, -lam), zU = max(0, lam): one side of every bound is 0, and IPOPT
# lifts it to warm_start_mult_bound_push (default 1e-3), which with the default
# mu_init (0.1) throws the optimum away: a re-solve of the shipped low gait then
# wandered for 375-497 iterations (issue 13).  With every push and fraction at
# 1e-9 the interior point starts where the last solve ended.  mu_init was chosen
# by measurement on the 100-node low-SCI gait (re-solve / 0.05 m/s step): 1e-9:
# 0 / 123 iterations, 1e-7: 0 / 141, 1e-6: 0 / 23, 1e-5: 0 / 20, 1e-4: 0 / 27.
# The same options serve an interpolated start of another mesh (no multipliers):
# 64 iterations from 100 to 40 nodes, against 103 with IPOPT's cold defaults.
# bioptim's warm start follows the same idea (1e-10 for mu_init and the pushes).
WARM_START_OPTIONS = {
    "warm_start_init_point": "yes",
    "mu_init": 1e-5,
    "warm_start_bound_push": 1e-9,
    "warm_start_bound_frac": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_slack_bound_frac": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
}


@dataclass
class Start:
    """A primal-dual starting point in a problem's (scaled) variable layout.

    ``w``: the decision vector; ``lam_x``/``lam_g``: bound and constraint
    multipliers (None: none, they start at 0 and the bound multipliers at the
    warm-start push); ``how``: a few words for the log.
    """
    w: np.ndarray
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None
    how: str = ""


class _Progress(ca.Callback):
    """IPOPT iteration callback printing one line every `every` iterations."""

    def __init__(self, nx, ng, lbg, ubg, every, stage, printer):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.lbg, self.ubg = nx, ng, lbg, ubg
        self.every, self.stage, self.printer = every, stage, printer
        self.iteration = 0
        self.construct("progress", {"enable_fd": False})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        if self.every and self.iteration % self.every == 0:
            g = np.asarray(arg[ca.nlpsol_out().index("g")]).ravel()
            viol = float(np.max(np.maximum(self.lbg - g, 0) + np.maximum(g - self.ubg, 0)))
            f = float(arg[ca.nlpsol_out().index("f")])
            self.printer(f"  {self.stage:<11} iter {self.iteration:5d}  objective "
                         f"{f:12.6g}  infeasibility {viol:9.2e}")
        self.iteration += 1
        return [0]


class Optimizer:
    """Builds problems once and solves them, with progress output.

    Keeps the last built :class:`GaitProblem` and its IPOPT solver, so repeated
    solves of the same structure (another speed, a warm start) skip the build.
    """

    def __init__(self, print_every: int = 10, printer: Callable[[str], None] | None = None):
        self.print_every = print_every
        self.printer = printer or (lambda s: print(s, file=sys.stderr, flush=True))
        self._cache_key = None
        self._problem = None
        self._solvers: dict = {}

    # ---------------------------------------------------------------- problem
    def problem(self, options: SolveOptions, model=None) -> GaitProblem:
        """The problem of `options` (on `model`, default ``load_model(options.body,
        second_order=False)``: the CasADi model reads the parameters, not the step),
        built unless the last one has the same structure: every model parameter
        but the actuators' strength factors (which are NLP parameters; which of
        them are 0 is structure), the phases, mesh, method, cost exponent and the
        optional constraints."""
        model = model if model is not None else load_model(options.body, second_order=False)
        key = (repr(_structure(model_parameters(model))),
               tuple(actuator_strengths(model) == 0.0), options.phases, options.nodes,
               options.method, options.p, options.max_slip, options.max_slide,
               options.min_clearance, options.max_step, options.activation_ceiling,
               options.max_cycle_time)
        if key != self._cache_key:
            t0 = time.perf_counter()
            phases = sequence(options.phases)
            problem = GaitProblem(model_functions(model), phases,
                                  intervals_per_phase(phases, options.nodes),
                                  method=options.method, p=options.p,
                                  bounds=Bounds(max_step=options.max_step,
                                                activation_ceiling=options.activation_ceiling,
                                                max_cycle_time=options.max_cycle_time),
                                  max_slip=options.max_slip,
                                  max_slide=options.max_slide,
                                  min_clearance=options.min_clearance)
            problem.build_time = time.perf_counter() - t0
            self._problem, self._cache_key, self._solvers = problem, key, {}
        return self._problem

    def _solver(self, problem: GaitProblem, options: SolveOptions, stage: str):
        key = (stage, options.tol, options.max_iter, options.max_wall_time)
        if key not in self._solvers:
            cb = _Progress(problem.nw, problem.g.shape[0], problem.lbg, problem.ubg,
                           self.print_every, stage, self.printer)
            opts = {
                "ipopt.tol": options.tol, "ipopt.constr_viol_tol": options.tol,
                "ipopt.max_iter": options.max_iter, "ipopt.print_level": 0,
                "ipopt.sb": "yes", "ipopt.linear_solver": "mumps", "print_time": False,
                "ipopt.mumps_pivot_order": 5,  # METIS: ~2.5x faster than the default here
                "iteration_callback": cb, "iteration_callback_step": 1,
            }
            if options.max_wall_time is not None:
                opts["ipopt.max_wall_time"] = float(options.max_wall_time)
            if stage == "warm":
                opts.update({"ipopt." + k: v for k, v in WARM_START_OPTIONS.items()})
            self._solvers[key] = (ca.nlpsol("gait", "ipopt", problem.nlp, opts), cb)
        return self._solvers[key]

    # ---------------------------------------------------------------- solving
    def solve(self, options: SolveOptions, guess: Solution | None = None,
              model=None, start: "Start | None" = None,
              variant: GuessVariant | None = None) -> Solution:
        """Predict a gait for `options`.

        Cold (no `guess`, no `start`): the key-pose guess, a feasibility stage,
        then the effort cost.  Warm from `guess` (a saved Solution of any mesh,
        method or speed, see :func:`warm_start`) or from `start` (a primal-dual
        point of this problem's layout, e.g. a continuation predictor): the
        effort stage alone, with IPOPT's warm-start options.  `variant` varies
        the cold key-pose guess (multistart).
        """
        t_start = time.perf_counter()
        model = model if model is not None else load_model(options.body, second_order=False)
        problem = self.problem(options, model)
        strength = actuator_strengths(model)
        lbw, ubw = problem.variable_bounds()
        if start is None and guess is not None:
            start = warm_start(problem, guess, options.speed)
        if start is None:
            w = np.clip(problem.pack(self._cold_values(problem, model, options, variant)),
                        lbw, ubw)
            lam, warm = None, False
            stages = [("feasibility", 0.0, options.rate_weight),
                      ("effort", 1.0, options.final_rate_weight)]
        else:
            if np.shape(start.w) != (problem.nw,):
                raise ValueError(f"the start has {np.size(start.w)} variables, the problem "
                                 f"{problem.nw}: a start belongs to one mesh and method")
            w = np.clip(start.w, lbw, ubw)
            lam = None if start.lam_x is None else (start.lam_x, start.lam_g)
            warm = True
            stages = [("effort", 1.0, options.final_rate_weight)]
        records = []
        for name, w_cost, w_rate in stages:
            # a later stage starts from the primal-dual point of the one before
            solver, cb = self._solver(problem, options, "warm" if warm else "cold")
            cb.stage, cb.iteration = name, 0
            args = dict(x0=w, lbx=lbw, ubx=ubw, lbg=problem.lbg, ubg=problem.ubg,
                        p=problem.parameters(options.speed, w_cost, w_rate, strength))
            if lam is not None:
                args.update(lam_x0=lam[0], lam_g0=lam[1])
            t0 = time.perf_counter()
            result = solver(**args)
            stats = solver.stats()
            w = np.asarray(result["x"]).ravel()
            lam = (np.asarray(result["lam_x"]).ravel(), np.asarray(result["lam_g"]).ravel())
            warm = True
            records.append({"stage": name, "status": stats["return_status"],
                            "iterations": int(stats["iter_count"]),
                            "time": time.perf_counter() - t0})
            if start is not None:
                records[-1]["start"] = start.how
            self.printer(f"  {name:<11} {stats['return_status']} after "
                         f"{stats['iter_count']} iterations ({records[-1]['time']:.1f} s)")
            if stats["return_status"] != "Solve_Succeeded":
                break
        params = problem.parameters(options.speed, 1.0, options.final_rate_weight, strength)
        return self._solution(problem, options, model_parameters(model), w, records, params,
                              time.perf_counter() - t_start, lam=lam)

    def _cold_values(self, problem, model, options, variant=None) -> dict:
        g = key_pose_guess(model, problem.phases, problem.intervals, options.speed, variant)
        values = {"x": g["x"].T, "u": g["u"].T, "qdd": g["qdd"].T, "durations": g["durations"]}
        if problem.method == "hermite-simpson":
            values.update(_midpoints(values))
        return values

    def _solution(self, problem, options, model_params, w, records, params, elapsed,
                  lam=None) -> Solution:
        v = problem.unpack(w)
        durations = v["durations"]
        t = node_times(durations, problem.intervals)
        # u is bounded (IPOPT may sit 1e-8 outside); activations are stored as solved
        u = np.clip(v["u"].T, 0.0, 1.0)
        x = v["x"].T.copy()
        extra = {"qdd": v["qdd"].T}
        if problem.method == "hermite-simpson":
            extra.update({"x_mid": v["x_mid"].T.copy(), "u_mid": np.clip(v["u_mid"].T, 0, 1),
                          "qdd_mid": v["qdd_mid"].T})
        if lam is not None:
            # the primal-dual point, so a warm start of the same structure starts exactly here
            extra.update({"nlp_w": np.asarray(w, float), "nlp_lam_x": lam[0],
                          "nlp_lam_g": lam[1]})
        last = records[-1]
        success = last["status"] == "Solve_Succeeded" and last["stage"] == "effort"
        violations = problem.violations(w, params)    # by constraint group, scaled
        versions = package_versions()
        return Solution(
            t=t, x=x, u=u,
            phase_names=[p.name for p in problem.phases],
            phase_contacts=[(p.tip_on, p.foot_on) for p in problem.phases],
            phase_durations=durations, phase_start_nodes=problem.phase_start_nodes(),
            objective=float(problem.effort_function(w)), status=last["status"],
            success=success, iterations=sum(r["iterations"] for r in records),
            solve_time=elapsed, options=options.to_dict(),
            model_params=model_params, versions=versions, extra=extra,
            diagnostics={"stages": records,
                         "constraint_violation": max(violations.values()),
                         "violations": violations,
                         "rate_term": float(problem.rate_function(w)),
                         "nlp_layout": problem.layout(),
                         "contact_law": contact_law(options),
                         "build_time": getattr(problem, "build_time", None)},
        )


def _structure(params: dict) -> dict:
    """``model_parameters`` without the actuators' strength factors: what a
    built problem is specific to (the strengths are NLP parameters)."""
    actuators = {name: {k: v for k, v in a.items() if k != "strength"}
                 for name, a in params["actuators"].items()}
    return dict(params, actuators=actuators)


def contact_law(options: SolveOptions) -> str:
    """How stance contacts were held, in words (recorded in every solution)."""
    if options.max_slide is None and options.max_slip is None:
        return "free slip: the published friction law alone (a loaded point may skate)"
    parts = []
    if options.max_slide is not None:
        parts.append(f"planted: within {options.max_slide} m of the strike point")
    if options.max_slip is not None:
        parts.append(f"stance speed <= {options.max_slip} m/s")
    return "; ".join(parts)


def _midpoints(values: dict) -> dict:
    """Midpoint guesses (averages of neighbouring nodes) for Hermite-Simpson."""
    avg = lambda a: 0.5 * (a[:, :-1] + a[:, 1:])  # noqa: E731
    return {"x_mid": avg(values["x"]), "u_mid": avg(values["u"]), "qdd_mid": avg(values["qdd"])}


def warm_start(problem: GaitProblem, guess: Solution, speed: float) -> Start:
    """The starting point of a warm start from a saved solution.

    A solution of the same NLP layout (mesh, method, phases, constraint groups)
    that kept its primal-dual point (``extra["nlp_w"]``, ``nlp_lam_x``,
    ``nlp_lam_g``) gives it back exactly, also at another speed; any other
    solution is interpolated in phase-normalized time (:func:`warm_values`) and
    starts without multipliers.
    """
    if same_layout(problem, guess):
        # As it is, also at another speed: scaling the forward motion to the new
        # speed moves the point off the optimum's other constraints, and a
        # 0.05 m/s step then takes 10-30x the iterations (measured).
        w = np.array(guess.extra["nlp_w"], float)
        return Start(w, np.array(guess.extra["nlp_lam_x"], float),
                     np.array(guess.extra["nlp_lam_g"], float),
                     "primal-dual point of the same layout")
    w = problem.pack(warm_values(problem, guess, speed))
    return Start(w, None, None, "interpolated primal point")


def same_layout(problem: GaitProblem, guess: Solution) -> bool:
    keys = ("nlp_w", "nlp_lam_x", "nlp_lam_g")
    if not all(k in guess.extra for k in keys):
        return False
    return (guess.diagnostics.get("nlp_layout") == problem.layout()
            and guess.extra["nlp_w"].shape == (problem.nw,)
            and guess.extra["nlp_lam_g"].shape == (problem.g.shape[0],))


def warm_values(problem: GaitProblem, guess: Solution, speed: float) -> dict:
    """Physical variable values on `problem`'s mesh from a saved solution.

    The guess is interpolated in phase-normalized time (phase k, fraction of its
    duration), so any mesh size or method can warm-start any other.  For another
    speed the forward position and velocity are scaled by speed/guess speed.
    """
    if guess.n_phases != len(problem.phases):
        raise ValueError(f"the warm-start solution has {guess.n_phases} phases, the problem "
                         f"{len(problem.phases)}: use a solution of the same phase sequence")
    tau = np.concatenate([k + np.arange(n) / n for k, n in enumerate(problem.intervals)]
                         + [[len(problem.phases)]])
    x, u = guess.interpolate(tau)
    ratio = speed / guess.speed
    x = x.copy()
    x[:, 0] *= ratio
    x[:, 5] *= ratio
    values = {"x": x.T, "u": u.T, "durations": guess.phase_durations.copy()}
    qdd = guess.extra.get("qdd")
    if qdd is not None and qdd.shape == (guess.n_nodes, 5):
        values["qdd"] = np.column_stack([np.interp(tau, guess.node_tau(), qdd[:, j])
                                         for j in range(5)]).T
    else:
        values["qdd"] = np.zeros((5, len(tau)))
    if problem.method == "hermite-simpson":
        mid_tau = 0.5 * (tau[:-1] + tau[1:])
        xm, um = guess.interpolate(mid_tau)
        xm = xm.copy()
        xm[:, 0] *= ratio
        xm[:, 5] *= ratio
        values.update({"x_mid": xm.T, "u_mid": um.T,
                       "qdd_mid": 0.5 * (values["qdd"][:, :-1] + values["qdd"][:, 1:])})
    return values


_DEFAULT = Optimizer()


def solve(options: SolveOptions | None = None, guess: Solution | None = None,
          optimizer: Optimizer | None = None, **kwargs) -> Solution:
    """Predict a gait.  ``solve(speed=1.0, sci="low")`` or ``solve(SolveOptions(...))``.

    Args:
        options: the solve options (or give them as keyword arguments).
        guess: a Solution to warm-start from (any mesh, method, speed), or None for
            the default key-pose guess with a feasibility stage.
        optimizer: reuse an :class:`Optimizer` (keeps the built problem).
    """
    options = options.replace(**kwargs) if options is not None else SolveOptions(**kwargs)
    return (optimizer or _DEFAULT).solve(options, guess=guess)
