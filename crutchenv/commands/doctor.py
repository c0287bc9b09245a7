"""Check that this machine can build, solve, simulate and render crutch gaits.

Reports, as a table (check, status, detail / fix): Python, the C compiler,
mujoco's version, the plugin library (build, load, model compile), rendering
with the current MUJOCO_GL and with egl and osmesa (each probed in a
subprocess, naming the Debian packages to install when one fails), ffmpeg
(imageio-ffmpeg's version and a tiny h264 encode), IPOPT (a tiny CasADi
solve), Gymnasium and matplotlib.  Exit status 0 if every essential check
passes, 1 otherwise.

Examples:
    crutchgait doctor
    crutchgait doctor --json > doctor.json
    MUJOCO_GL=osmesa crutchgait doctor
"""

from __future__ import annotations


def add_arguments(parser) -> None:
    parser.add_argument("--json", action="store_true",
                        help="print the results as JSON (machine-readable)")
    parser.add_argument("--probe-timeout", type=float, default=60.0,
                        help="seconds to wait for each rendering probe (default 60)")


def run(args) -> int:
    import json

    from crutchenv import doctor

    checks = doctor.run_checks(probe_timeout=args.probe_timeout)
    ok = doctor.essential_ok(checks)
    if args.json:
        print(json.dumps({"ok": ok, "environment": doctor.environment(),
                          "checks": [c.as_dict() for c in checks]}, indent=2))
    else:
        print(doctor.format_table(checks))
    return 0 if ok else 1
