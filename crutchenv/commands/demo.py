"""The whole pipeline on the two reference cases: solve, validate, render, compare.

For low SCI (all hip muscles) and high SCI (no hip muscle control) at one
speed, by default the reference speed of the shipped gaits (0.5 m/s), on the
mesh of each case's environment gait (``crutchenv.references.ENV_REFERENCES``:
100 trapezoidal nodes for low SCI, 200 for high SCI, whose finer mesh resolves
the foot strike that 100 nodes leave unresolved; see the README's "Controller"), with effort
cost and planted contacts:

1. solve into solutions/<case>.npz along the default path (optimize/paths.py):
   at the reference speed a re-solve of the shipped gait, the best of a
   documented 18-start multistart, from its own primal-dual point (it must stay
   put: that checks the optimum against the current model and solver); at
   another speed, branch-following continuation from it; with --cold, one cold
   solve from the key-pose guess instead (a single local optimum); or reuse a
   file that is there and still valid (converged, same options, same model);
2. validate it: replay it open loop in MuJoCo (the consistency checks) and walk
   it closed loop under its tracking controller for 5 cycles at the default
   physics, write the report solutions/<case>.validation.json and say which
   check the gait passed (open-loop consistency, closed-loop walking, or both);
3. render videos/<case>.mp4 (headless) and figures/<case>_strobe.png, figures/<case>_plots.png;
4. print a table comparing the gaits, and write figures/compare_plots.png.

A second run reuses everything that is still valid and is fast.  A case that
does not converge is reported and skipped; the exit code is then 1.

Example:
    crutchgait demo                      # both cases
    crutchgait demo --cases low --no-video
    crutchgait demo --cases low --nodes 40   # a quick, coarser run
"""

from __future__ import annotations

from pathlib import Path

CASES = ("low", "high")
CLOSED_LOOP_CYCLES = 5


def add_arguments(parser) -> None:
    parser.add_argument("--cases", default="low,high",
                        help="comma-separated cases among low, high (default: both)")
    parser.add_argument("--speed", type=float, default=None,
                        help="walking speed of both cases, m/s (default: the shipped gaits' "
                             "0.5; see the README's speed map for each case's range)")
    parser.add_argument("--cold", action="store_true",
                        help="solve each case cold from the key-pose guess (one local optimum) "
                             "instead of the default path")
    parser.add_argument("--nodes", type=int, default=None,
                        help="mesh intervals of both solves (default: each case's environment "
                             "gait's, 100 low and 200 high; fewer for a quick, coarser run, "
                             "e.g. 40)")
    parser.add_argument("--solutions", type=Path, default=Path("solutions"),
                        help="folder for solution files (default solutions/)")
    parser.add_argument("--videos", type=Path, default=Path("videos"),
                        help="folder for videos (default videos/)")
    parser.add_argument("--figures", type=Path, default=Path("figures"),
                        help="folder for figures (default figures/)")
    parser.add_argument("--no-video", action="store_true", help="skip the videos")
    parser.add_argument("--force", action="store_true",
                        help="re-solve and re-render even if valid results exist")


def _say(msg: str) -> None:
    print(f"[demo] {msg}", flush=True)


def _existing(path: Path, options, params):
    """A saved solution that is still valid for these options and model, or None."""
    from crutchenv.solution import Solution, SolutionError
    if not path.exists():
        return None
    try:
        solution = Solution.load(path)
        solution.check_model(params)
    except SolutionError as exc:
        _say(f"{path} is not reusable ({str(exc).splitlines()[0]}); solving again")
        return None
    same = all(solution.options.get(k) == v for k, v in options.to_dict().items())
    return solution if solution.success and same else None


def case_nodes(case: str) -> int:
    """The mesh of a case's environment gait (its shipped file's settings)."""
    from crutchenv.references import ENV_REFERENCES, SETTINGS
    from optimize.solve import SolveOptions
    return SETTINGS[ENV_REFERENCES[case]].get("nodes", SolveOptions.nodes)


def _solve(case: str, folder: Path, force: bool, optimizer, speed: float | None,
           nodes: int | None = None, cold: bool = False):
    from crutchenv.body import Body
    from crutchenv.model import load_model, model_parameters
    from optimize.paths import solve_default
    from optimize.solve import SolveOptions

    options = SolveOptions(Body(sci=case), nodes=nodes or case_nodes(case))
    if speed is not None:
        options = options.replace(speed=speed)
    path = folder / f"{case}.npz"
    params = model_parameters(load_model(options.body))
    solution = None if force else _existing(path, options, params)
    if solution is not None:
        _say(f"{case}: reusing {path}")
        return solution, path
    _say(f"{case}: solving (sci={case}, {options.speed} m/s, {options.nodes} nodes)")
    solution = (optimizer.solve(options) if cold
                else solve_default(options, optimizer=optimizer, printer=_say))
    if not solution.success:
        failed = folder / f"{case}.failed.npz"
        solution.save(failed)
        note = solution.diagnostics.get("range_note", "")
        _say(f"{case}: did not converge ({solution.status}); last iterate in {failed}. {note}")
        return None, path
    solution.save(path)
    _say(f"{case}: J={solution.objective:.4f}, cycle {solution.cycle_time:.2f} s, "
         f"{solution.solve_time:.1f} s -> {path}")
    return solution, path


def _validate(case, solution, path: Path, force: bool) -> dict:
    from crutchenv.atomic import write_json
    from optimize.validate import format_report, validate, verdict
    out = path.with_suffix(".validation.json")
    report = None if force else reusable_report(out, path)
    if report is not None:
        _say(f"{case}: reusing {out}")
        _say(f"{case}: {verdict(report)}")
        return report
    report = validate(solution, closed_loop_cycles=CLOSED_LOOP_CYCLES)
    print(format_report(report))
    write_json(out, report, indent=2, default=float)
    _say(f"{case}: {report['verdict']} -> {out}")
    return report


def reusable_report(out: Path, solution_path: Path) -> dict | None:
    """The validation report ``out`` of the solution file ``solution_path`` if it
    can stand for a new one, else None: newer than the solution, with the
    closed-loop walk (older reports lack it), and made by this software
    (``report["versions"]`` equal to :func:`optimize.validate.validation_versions`:
    another MuJoCo or other plugin sources may walk the gait differently)."""
    import json

    from optimize.validate import validation_versions
    if not out.exists() or out.stat().st_mtime < solution_path.stat().st_mtime:
        return None
    try:
        report = json.loads(out.read_text())
    except (OSError, ValueError):
        return None
    if report.get("closed_loop") is None or report.get("versions") != validation_versions():
        return None
    return report


def _fresh(target: Path, source: Path, force: bool) -> bool:
    return not force and target.exists() and target.stat().st_mtime >= source.stat().st_mtime


def _render(case, solution, path: Path, args) -> None:
    from crutchenv import figures
    args.figures.mkdir(parents=True, exist_ok=True)
    strobe = args.figures / f"{case}_strobe.png"
    plots = args.figures / f"{case}_plots.png"
    if not _fresh(strobe, path, args.force):
        figures.strobe([solution], strobe, labels=[f"{case} SCI"], spread=0.25)
        figures.plots([solution], plots, labels=[f"{case} SCI"])
        _say(f"{case}: wrote {strobe} and {plots}")
    if args.no_video:
        return
    from crutchenv.render import render_solution_video
    video = args.videos / f"{case}.mp4"
    if _fresh(video, path, args.force):
        _say(f"{case}: reusing {video}")
        return
    args.videos.mkdir(parents=True, exist_ok=True)
    render_solution_video(solution, video, cycles=2)
    _say(f"{case}: wrote {video}")


def run(args) -> int:
    from crutchenv import figures
    from crutchenv.features import format_table, gait_features
    from optimize.solve import Optimizer

    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        raise ValueError(f"--cases: unknown {unknown}; choose from {CASES}")
    args.solutions.mkdir(parents=True, exist_ok=True)
    optimizer = Optimizer(print_every=50)
    done, failed = {}, []
    for case in cases:
        try:
            solution, path = _solve(case, args.solutions, args.force, optimizer, args.speed,
                                    args.nodes, args.cold)
        except ValueError as exc:          # e.g. a speed outside the known range
            _say(f"{case}: {exc}")
            failed.append(case)
            continue
        if solution is None:
            failed.append(case)
            continue
        report = _validate(case, solution, path, args.force)
        _render(case, solution, path, args)
        done[case] = (solution, report)
    if done:
        labels = [f"{c} SCI" for c in done]
        print()
        print(format_table([gait_features(s) for s, _ in done.values()], labels))
        if len(done) > 1:
            out = args.figures / "compare_plots.png"
            figures.plots([s for s, _ in done.values()], out, labels=labels)
            _say(f"wrote {out}")
    if failed:
        _say(f"not converged: {', '.join(failed)} (see the README's feasible-speed table)")
        return 1
    return 0
