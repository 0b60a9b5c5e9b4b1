"""The ``rsip`` command line: thin wrappers that parse arguments, call one library function and
write files. ``main(argv) -> int``.

Exit status: 0 done; 1 ``reproduce`` finished with failed stages (see its ``summary.json``);
2 bad input or a failure (one line ``rsip CMD: error: ...`` on stderr); 130 interrupted (SIGINT
or SIGTERM). A command that fails or is interrupted leaves none of its outputs behind: the files
it wrote are removed, and so is an output folder it created (``reproduce`` keeps the stages it
finished, :func:`rsip.reproduce.reproduce`).

What the library reports goes to stderr while a command runs: its log records (the ``rsip``
logger, ``INFO`` and up, one line each) and its progress (:mod:`rsip.progress`: a bar on a
terminal; the studies of ``rsip transfer`` a line per run). ``--json`` output stays on stdout.
"""

from __future__ import annotations

import argparse
import contextlib
import contextvars
import inspect
import json
import logging
import os
import sys
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path

__all__ = ["build_parser", "main"]


class _Outputs:
    """What one command writes: the output folders it created and whether their files are kept
    on failure (the files themselves are recorded by :func:`rsip.io.recording_writes`)."""

    def __init__(self) -> None:
        self.created: list[list[Path]] = []  # per _out_dir call, the new folders, deepest first
        self.keep = False

    def discard(self, written: list[Path]) -> None:
        """Remove the files the command wrote (unless a folder asked to keep them) and then the
        folders it created, where empty."""
        from rsip.io import remove_files

        if not self.keep:
            remove_files(written)
        for folders in reversed(self.created):
            _remove_empty(folders)


def _remove_empty(folders: list[Path]) -> None:
    for d in folders:  # deepest first
        try:
            d.rmdir()
        except OSError:  # not empty (kept files), or already gone
            break


_OUTPUTS: contextvars.ContextVar[_Outputs | None] = contextvars.ContextVar("rsip_cli_outputs", default=None)


def _out_dir(path: str, *, keep_on_failure: bool = False) -> Path:
    """Create (if needed) and check the output folder ``path``. A failure of the running command
    removes the folder again if this created it and it is empty; ``keep_on_failure``: the
    command's files are not removed (it commits its own, like ``reproduce``)."""
    out = Path(path)
    created = [d for d in (out, *out.parents) if not d.exists()]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _remove_empty(created)
        raise ValueError(f"cannot create output folder {out}: {exc}") from None
    outputs = _OUTPUTS.get()
    if outputs is not None:
        outputs.created.append(created)
        outputs.keep |= keep_on_failure
    if not os.access(out, os.W_OK):
        raise ValueError(f"output folder {out} is not writable")
    return out


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


@contextlib.contextmanager
def _log_to_stderr():
    """The ``rsip`` logger's records (``INFO`` and up) as one line each on stderr while a command
    runs; the handler and the level are removed again afterwards (importing rsip configures none)."""
    log = logging.getLogger("rsip")
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    level = log.level
    log.addHandler(handler)
    if log.getEffectiveLevel() > logging.INFO:
        log.setLevel(logging.INFO)
    try:
        yield
    finally:
        log.removeHandler(handler)
        log.setLevel(level)


def _progress_lines(args, label: str):
    """A study's ``progress``: a line on stderr per run (:func:`rsip.progress.as_lines`), none
    with ``--json``."""
    from rsip.progress import as_lines

    return False if args.json else as_lines(lambda line: print(line, file=sys.stderr, flush=True), label)


def _run_command(args: argparse.Namespace) -> int:
    """Run ``args.func`` the one way every subcommand runs: a project error (:class:`RsipError`,
    ``ValueError``, ``OSError``) becomes one line on stderr and status 2, an interrupt (SIGINT,
    SIGTERM) status 130; either way the outputs the command wrote are removed first."""
    from rsip.errors import RsipError
    from rsip.io import interrupt_in_chain, interrupts_ignored, recording_writes, sigterm_as_interrupt

    outputs = _Outputs()
    token = _OUTPUTS.set(outputs)
    try:
        with sigterm_as_interrupt(), _log_to_stderr(), recording_writes() as written:
            try:
                return int(args.func(args) or 0)
            except BaseException as exc:
                with interrupts_ignored():
                    outputs.discard(written)
                interrupt = interrupt_in_chain(exc)
                if interrupt is not None and interrupt is not exc:  # a clean-up error on the way out
                    raise interrupt from None
                raise
    except (RsipError, ValueError, OSError) as exc:
        print(f"rsip {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"rsip {args.command}: interrupted"
              + ("" if outputs.keep else "; the files it had written are removed"), file=sys.stderr)
        return 130
    finally:
        _OUTPUTS.reset(token)


def _cmd_simulate(args) -> int:
    import numpy as np

    from rsip._check import check_outputs
    from rsip.figures import save_figure
    from rsip.sim import simulate

    scn = _scenario(args.scenario, args.param, kind="reference", command="rsip simulate")
    name = _model_name(args.model or (scn.model if scn is not None else "CP"))
    t_final = args.t_final if args.t_final is not None else (
        None if scn is not None else DEFAULT_SIMULATE_T_FINAL)
    if t_final is not None and all(np.isfinite([t_final, args.dt])) and t_final > 0.0 and args.dt > 0.0:
        # the output cap of rsip.simulate, named as this command spells its options
        check_outputs(0.0, t_final, args.dt, names=("--t-final", "--dt"))
    if scn is None:
        model = _model(name, _params(args.param))
    out = _out_dir(args.out)
    t_start = time.perf_counter()
    if scn is None:  # open loop from a tilted rest state
        x0 = np.zeros(2 * model.nq)
        x0[0] = args.theta_r0
        traj = simulate(model, t_final=t_final, x0=x0, dt_out=args.dt, progress=not args.json)
        stem = f"open_loop_{name.lower()}"
    else:
        from rsip.scenario import run_scenario

        traj = run_scenario(scn, model=name, t_final=t_final, progress=not args.json).trajectory
        stem = f"{scn.name}_{name.lower()}"
    traj.save(out / f"{stem}.npz")
    save_figure(traj.plot(), out / stem)
    summary = {
        "model": name,
        "scenario": None if scn is None else scn.name,
        "params": traj.meta.get("params"),
        "t_final": float(traj.t[-1]),
        "q_final": traj.q[-1].tolist(),
        "tip_final": traj.tip[-1].tolist(),
        "energy_balance_error_J": float(np.max(np.abs(traj.energy - traj.energy[0]
                                                      - (traj.work_in - traj.dissipated)))),
        "wall_s": time.perf_counter() - t_start,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {out / f'{stem}.npz'} and {out / f'{stem}.png'}")
    return 0


DEFAULT_SIMULATE_T_FINAL = 10.0
"""``rsip simulate``'s open-loop horizon [s] (a scenario run takes the scenario's)."""


def _param_pair(text: str) -> tuple[str, float | int]:
    """``--param NAME=VALUE`` as ``(name, value)``: ``NAME`` a :class:`rsip.Params` field, ``VALUE``
    an integer for ``n``, else a number (``inf`` for ``tau_max``). The range is checked when the
    parameters are built (:class:`rsip.Params` names the field and its range)."""
    import dataclasses
    import math

    from rsip.params import Params

    fields = {f.name: f for f in dataclasses.fields(Params)}
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=VALUE (e.g. L=0.6); NAME is one of "
                                         f"{', '.join(fields)}")
    key, val = (t.strip() for t in text.split("=", 1))
    if key not in fields:
        raise argparse.ArgumentTypeError(f"{key!r} is not a Params field; valid: {', '.join(fields)}")
    integer = fields[key].type in (int, "int")
    try:
        value = int(val) if integer else float(val)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{key} must be {'an integer' if integer else 'a number'}, "
                                         f"got {val!r}") from None
    if not integer and not math.isfinite(value) and not (key == "tau_max" and value == math.inf):
        raise argparse.ArgumentTypeError(f"{key} must be finite{' (or inf)' if key == 'tau_max' else ''}, "
                                         f"got {val!r}")
    return key, value


def _params(pairs, base=None):
    """``base`` (default :class:`rsip.Params`'s, the paper's) with the ``--param`` pairs applied;
    ValueError naming a field given twice or out of its range."""
    from rsip.params import Params

    changes: dict = {}
    for key, value in pairs or ():
        if key in changes:
            raise ValueError(f"--param {key} given twice ({changes[key]:g} and {value:g})")
        changes[key] = value
    base = Params() if base is None else base
    try:
        return base.replace(**changes) if changes else base
    except ValueError as exc:
        raise ValueError(f"--param: {_one_line(exc)}") from None


def _scenario(source, pairs, *, kind: str | None, command: str):
    """The scenario ``source`` (a name, a TOML path, or None: none) with the ``--param`` pairs
    applied to its ``[params]``; ``kind``: the scenario kind the command runs."""
    if source is None:
        return None
    import dataclasses

    from rsip.scenario import load_scenario

    scn = load_scenario(source, kind=kind, command=command)
    return dataclasses.replace(scn, params=_params(pairs, scn.params)) if pairs else scn


def _add_params(parser: argparse.ArgumentParser, *, what: str) -> None:
    """``--param NAME=VALUE`` (repeatable) on ``parser``."""
    import dataclasses

    from rsip.params import Params

    names = ", ".join(f.name for f in dataclasses.fields(Params))
    parser.add_argument("--param", action="append", type=_param_pair, default=None, metavar="NAME=VALUE",
                        help=f"a rsip.Params field of {what} (repeatable; SI units, radians): {names}; "
                             "e.g. --param L=0.6 --param dm=0.1 (default: the paper's rod)")


def _check_recorded_params(pairs, trajs, paths) -> None:
    """``--param`` of ``rsip render``: each trajectory must have been simulated with those values
    (its ``meta["params"]``); ValueError naming the file, the field and both values."""
    for key, value in pairs or ():
        for traj, path in zip(trajs, paths, strict=True):
            recorded = traj.meta.get("params", {}).get(key)
            if recorded is None:
                raise ValueError(f"{path}: --param {key}: the file records no {key} to check against")
            if not (recorded == value or abs(float(recorded) - float(value)) <= 1e-12 * max(1.0, abs(value))):
                raise ValueError(f"{path} was simulated with {key} = {recorded:g}, not --param {key}={value:g}: "
                                 "a trajectory is drawn with the rod it was simulated with")


def _scenario_help() -> str:
    """The scenario schema for ``--help`` (the tables of :mod:`rsip.scenario`'s documentation)."""
    from rsip import scenario

    doc = scenario.__doc__ or ""
    body = doc.split("\n\n", 1)[-1].strip()
    names = ", ".join(scenario.scenario_names())
    return (f"scenario files (TOML; built in: {names}; the schema is rsip.scenario's, "
            f"`python -m pydoc rsip.scenario`):\n\n{body}\n\n--param NAME=VALUE overrides the scenario's "
            "[params].")


def _cmd_reproduce(args) -> int:
    from rsip.errors import RsipError
    from rsip.reproduce import ReproduceInterrupted, check_stages, reproduce

    only = None if args.only is None else [s.strip() for s in args.only.split(",")]
    check_stages(only, what="--only")
    # the stages commit their own files; on a failure here only an empty new folder goes
    out = _out_dir(args.out, keep_on_failure=True)
    try:
        reproduce(out=out, quick=args.quick, json_summary=args.json, only=only, workers=args.workers)
    except ReproduceInterrupted as exc:
        print(f"rsip reproduce: {exc}", file=sys.stderr)
        return 130
    except RsipError as exc:
        print(f"rsip reproduce: {_one_line(exc)} (see {out / 'summary.json'})", file=sys.stderr)
        return 1
    return 0


def _cmd_bench(args) -> int:
    from rsip.bench import format_table, run_benchmarks, write_results

    out = _out_dir(args.out)
    rows = run_benchmarks(quick=args.quick, progress=not args.json)
    write_results(rows, out)
    if args.json:
        import dataclasses

        print(json.dumps([dataclasses.asdict(r) for r in rows]))
    else:
        print(format_table(rows))
    return 0


def _model_name(name: str) -> str:
    """The registry's name of ``--model`` (CP, SP or an alias): these commands need a model of the
    dynamics contract (:mod:`rsip.registry`)."""
    from rsip.registry import model_kind

    return model_kind(name, what="--model", contract=True)


def _model(name: str, params=None):
    """The model ``name`` (CP, SP) on ``params`` (default the paper's)."""
    from rsip.params import Params
    from rsip.registry import build_model

    return build_model(_model_name(name), Params() if params is None else params)


def _cmd_equilibria(args) -> int:
    import numpy as np

    from rsip.analysis import critical_angle, trace_zero_dynamics, zero_dynamics_equilibria
    from rsip.figures import save_figure

    scn = _scenario(args.scenario, args.param, kind=None, command="rsip equilibria")
    args.model = _model_name(args.model or (scn.model if scn is not None else "CP"))
    model = _model(args.model, scn.params if scn is not None else _params(args.param))
    if args.dm is None:  # the rod's own payload (its params.dm)
        args.dm = model.params.dm
    out = _out_dir(args.out)
    emap = trace_zero_dynamics(model, dm=args.dm)
    stem = out / f"equilibria_{args.model}_dm{args.dm:g}"
    emap.save(f"{stem}.npz")
    emap.to_csv(f"{stem}.csv")
    save_figure(emap.plot(), stem)
    summary = {"model": args.model, "dm": args.dm, "params": model.params.to_dict(),
               "theta_star": critical_angle(model, dm=args.dm), "files": [f"{stem}.npz", f"{stem}.csv", f"{stem}.png"]}
    if args.theta_rd is not None:
        eqs = zero_dynamics_equilibria(model, args.theta_rd, dm=args.dm)
        summary["theta_rd"] = args.theta_rd
        summary["equilibria"] = [{"q": np.asarray(e.q).tolist(), "stable": bool(e.stable), "kind": e.kind,
                                  "eigenvalues": np.asarray(e.eigenvalues).tolist()} for e in eqs]
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"theta_rd*({args.dm:g} kg) = {summary['theta_star']:.10f} rad ({args.model}); wrote {stem}.*")
        for e in summary.get("equilibria", []):
            print(f"  q = {np.round(e['q'], 6).tolist()}  {e['kind']}")
    return 0


def _cmd_pick_place(args) -> int:
    from rsip.figures import save_figure
    from rsip.scenario import run_scenario

    args.model = _model_name(args.model)
    scn = _scenario(args.scenario, args.param, kind="pick_place", command="rsip pick-place")
    out = _out_dir(args.out)
    res = run_scenario(scn, model=args.model, progress=not args.json)
    res.trajectory.save(out / f"pick_place_{args.model}.npz")
    save_figure(res.plot(), out / f"pick_place_{args.model}")
    summary = res.summary()
    if args.json:
        print(json.dumps(summary, default=str))
    else:
        print(f"snap at {res.snap_time:.3f} s, place error {res.place_error * 1e3:.2f} mm; wrote "
              f"{out / f'pick_place_{args.model}.npz'}")
    return 0


def _cmd_render(args) -> int:
    from rsip.registry import model_kind
    from rsip.render import load_trajectory, model_from_trajectory, render_trajectories, trajectory_label

    trajs = []
    for path in args.trajectory:
        try:
            trajs.append(load_trajectory(path))
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            # a missing, truncated or foreign file (np.load raises several kinds)
            raise ValueError(f"cannot read trajectory {path}: {_one_line(exc)}") from None
    expect = [None] * len(trajs)
    if args.model is not None:
        names = [m.strip() for m in args.model.split(",")]
        if len(names) not in (1, len(trajs)):
            raise ValueError(f"--model must name one model or one per trajectory ({len(trajs)}), "
                             f"got {len(names)}: {args.model!r}")
        expect = [model_kind(m, what="--model") for m in names] * (len(trajs) // len(names))
    models = []
    for path, traj, kind in zip(args.trajectory, trajs, expect, strict=True):
        try:
            models.append(model_from_trajectory(traj, expect=kind))
        except ValueError as exc:
            raise ValueError(f"{path}: {_one_line(exc)}" + (f" (--model {kind})" if kind else "")) from None
    _check_recorded_params(args.param, trajs, args.trajectory)
    labels = [trajectory_label(t) for t in trajs]
    if len(set(labels)) < len(labels):  # the same kind of run twice: tell them apart by file
        labels = [f"{lb}: {Path(p).stem}" for lb, p in zip(labels, args.trajectory, strict=True)]
    out = Path(args.video)
    _out_dir(str(out.parent))
    opts = {k: v for k, v in (("fps", args.fps), ("speed", args.speed), ("width", args.width),
                              ("height", args.height)) if v is not None}
    res = render_trajectories(trajs, path=out, models=models, labels=labels, title=args.title, **opts)
    msg = {"path": str(res.path), "frames": res.n_frames, "width": res.width, "height": res.height,
           "labels": labels}
    print(json.dumps(msg) if args.json else f"wrote {res.path} ({res.n_frames} frames: {', '.join(labels)})")
    return 0


def _cmd_sweep(args) -> int:
    from rsip.sweep import sweep_status

    _OUTPUTS.get().keep = True  # the rows written so far are results: a re-run resumes from them
    return sweep_status(args)


def _cmd_models(args) -> int:
    from rsip.mujoco import write_models

    out = _out_dir(args.out)
    paths = write_models(out, **({} if args.n_links is None else {"n_links": args.n_links}))
    print(json.dumps({k: str(v) for k, v in paths.items()}) if args.json else
          "wrote " + ", ".join(str(v) for v in paths.values()))
    return 0


DEFAULT_TRANSFER_PLANTS = "CP,chain:21"


def _cmd_transfer(args) -> int:
    """Run the study, then write its files together (:func:`rsip.transfer.staged_outputs`): a run
    that fails or is interrupted leaves ``--out`` as it was. A figure that fails does not cost the
    data: the data files are written, the figure's error is reported and the status is 1."""
    from rsip.transfer import controller_names, parse_plants, staged_outputs, transfer_study
    from rsip.transfer.controllers import resolve_controllers
    from rsip.transfer.study import DATA_FILES, FIGURE_FILES

    if args.samples is not None or args.uncertainty is not None:
        return _cmd_transfer_monte_carlo(args)
    for flag, v in (("--seed", args.seed), ("--workers", args.workers)):
        if v is not None:
            raise ValueError(f"{flag} belongs to a Monte Carlo study: give --samples and --uncertainty too")
    plants = parse_plants(args.plants or DEFAULT_TRANSFER_PLANTS)  # bad specs and names fail here, before anything runs
    if args.controller is None:
        names = list(controller_names())
    else:
        names = [c.strip() for c in args.controller.split(",")]
        if not all(names):
            raise ValueError(f"--controller: empty name in {args.controller!r}; give one or more of "
                             f"{', '.join(controller_names())}, comma-separated (or leave --controller out for all)")
    resolve_controllers(names)
    # the files are staged and committed together at the end, so nothing of ours is removed on failure
    out = _out_dir(args.out, keep_on_failure=True)
    plans = None if args.plan is None else [p.strip() for p in args.plan.split(",")]
    scenario = _scenario(args.scenario, args.param, kind=None, command="rsip transfer") if args.param else args.scenario
    study = transfer_study(plants, controllers=names, scenario=scenario, plan=plans, t_final=args.t_final,
                           control_period=args.control_period, tracking_tol=args.tracking_tol,
                           progress=_progress_lines(args, "transfer"))
    figure_error = None
    with staged_outputs(out, DATA_FILES + FIGURE_FILES) as stage:
        paths = [out / p.name for p in study.save(stage)]
        try:
            study.plot(stage / "transfer")
        except Exception as exc:  # noqa: BLE001 - a figure never costs the data: reported below
            figure_error = exc
            for name in FIGURE_FILES:  # no figure rather than half of one
                (stage / name).unlink(missing_ok=True)
        else:
            paths += [out / name for name in FIGURE_FILES]
    if args.json:
        print(json.dumps({"rows": study.rows, "files": [str(p) for p in paths], "known": study.meta["known"],
                          "tracking_tol": study.meta["tracking_tol"]}, allow_nan=False))
    else:
        print(study.table())
        print(f"wrote {', '.join(str(p) for p in paths)}")
    if figure_error is not None:
        print(f"rsip transfer: the figure failed ({type(figure_error).__name__}: {_one_line(figure_error)}); "
              f"the data are in {out / 'transfer.json'}", file=sys.stderr)
        return 1
    return 0


DEFAULT_MC_PLANT = "chain:21"


def _monte_carlo_source(args) -> tuple[object, int, int]:
    """``(uncertainty, samples, seed)`` from ``--uncertainty`` (text, or a TOML file whose
    ``[monte_carlo]`` table has ``samples``, ``seed`` and ``uncertainty``, as a sweep file's) and
    ``--samples`` / ``--seed`` (which override the file's)."""
    import tomllib

    text, samples, seed = args.uncertainty, args.samples, args.seed
    if text is None:
        raise ValueError("--samples needs --uncertainty (e.g. --uncertainty 'J_r=0.005..0.02,k=+-10%', or a TOML "
                         "file with a [monte_carlo] table)")
    uncertainty = text
    if text.strip().endswith(".toml"):
        path = Path(text.strip())
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"--uncertainty: cannot read {path}: {exc}") from None
        mc = data.get("monte_carlo")
        if not isinstance(mc, dict) or "uncertainty" not in mc:
            raise ValueError(f"--uncertainty: {path} has no [monte_carlo] table with an 'uncertainty' table")
        uncertainty = mc["uncertainty"]
        samples = mc.get("samples") if samples is None else samples
        seed = mc.get("seed", data.get("seed")) if seed is None else seed
    if samples is None:
        raise ValueError("--uncertainty needs --samples N (the number of plants drawn)")
    return uncertainty, samples, 0 if seed is None else seed


def _cmd_transfer_monte_carlo(args) -> int:
    """``rsip transfer --samples N --uncertainty ...``: :func:`rsip.transfer.monte_carlo` on one
    plant; the samples are written to ``--out`` as they finish (a re-run resumes), the study and
    its figures at the end."""
    from rsip.transfer import staged_outputs
    from rsip.transfer.monte_carlo import FIGURE_FILES, SAMPLES_DIR, monte_carlo

    uncertainty, samples, seed = _monte_carlo_source(args)
    plants = [p.strip() for p in (args.plants or DEFAULT_MC_PLANT).split(",")]
    if len(plants) != 1:
        raise ValueError(f"--plants: a Monte Carlo study runs on one nominal plant, got {args.plants!r}")
    controller = "robust" if args.controller is None else args.controller.strip()
    if "," in controller:
        raise ValueError(f"--controller: a Monte Carlo study runs one controller, got {args.controller!r}")
    if args.plan is not None:
        raise ValueError("--plan: a Monte Carlo study of a pick_place scenario runs the plan made on the design model")
    scenario = _scenario(args.scenario, args.param, kind=None, command="rsip transfer") if args.param else args.scenario
    out = _out_dir(args.out, keep_on_failure=True)  # the samples written so far are kept: a re-run resumes
    study = monte_carlo(design=_design_name(scenario), plant=plants[0], uncertainty=uncertainty, samples=samples,
                        seed=seed, controller=controller, scenario=scenario, t_final=args.t_final,
                        control_period=args.control_period, tracking_tol=args.tracking_tol,
                        workers=args.workers or 1, out=out, progress=_progress_lines(args, "monte carlo"))
    paths = [out / n for n in ("monte_carlo.json", "monte_carlo.csv")]
    figure_error = None
    with staged_outputs(out, FIGURE_FILES) as stage:
        try:
            study.plot_success(path=stage / "monte_carlo_success")
            study.plot_errors(path=stage / "monte_carlo_errors")
        except Exception as exc:  # noqa: BLE001 - a figure never costs the data: reported below
            figure_error = exc
            for name in FIGURE_FILES:
                (stage / name).unlink(missing_ok=True)
        else:
            paths += [out / name for name in FIGURE_FILES]
    if args.json:
        print(json.dumps({"summary": study.summary(), "rows": study.rows, "files": [str(p) for p in paths]},
                         allow_nan=False, default=str))
    else:
        print(study.table())
        print(f"wrote {', '.join(str(p) for p in paths)} (samples in {out / SAMPLES_DIR})")
    if figure_error is not None:
        print(f"rsip transfer: the figures failed ({type(figure_error).__name__}: {_one_line(figure_error)}); "
              f"the data are in {out / 'monte_carlo.json'}", file=sys.stderr)
        return 1
    return 0


def _design_name(scenario) -> str:
    """The design model's name of a scenario (a name, path or Scenario)."""
    from rsip.scenario import Scenario, load_scenario

    return (scenario if isinstance(scenario, Scenario) else load_scenario(scenario)).model


def build_parser() -> argparse.ArgumentParser:
    from rsip.registry import ALIASES, model_names
    from rsip.sim import simulate

    names = model_names(contract=True)
    aliases = [a for a, n in ALIASES.items() if n in names]
    models = " or ".join(names) + (f" ({', '.join(aliases)} accepted)" if aliases else "")
    ap = argparse.ArgumentParser(prog="rsip", description="R-Soft Inverted Pendulum toolkit")
    sub = ap.add_subparsers(dest="command", required=True)
    schema = _scenario_help()
    raw = argparse.RawDescriptionHelpFormatter

    sp = sub.add_parser("simulate", help="open-loop run from a tilted rest state, or a scenario's closed-loop run",
                        epilog=schema, formatter_class=raw)
    sp.add_argument("--scenario", default=None,
                    help="a 'reference' scenario (name or TOML path, e.g. fig5_step): run its model, reference, "
                         "controller and initial state instead of the open-loop run")
    sp.add_argument("--model", default=None, help=f"{models}; default CP (or the scenario's)")
    _add_params(sp, what="the rod")
    sp.add_argument("--t-final", type=float, default=None,
                    help=f"end time [s] (default {DEFAULT_SIMULATE_T_FINAL:g}, or the scenario's)")
    sp.add_argument("--theta-r0", type=float, default=0.3, help="initial base angle [rad] of the open-loop run")
    dt_out = inspect.signature(simulate).parameters["dt_out"].default
    sp.add_argument("--dt", type=float, default=dt_out, help=f"output interval [s] (default {dt_out:g}, "
                    "rsip.simulate's)")
    sp.add_argument("--out", default="out", help="output folder (default out/)")
    sp.add_argument("--json", action="store_true", help="print key numbers as JSON")
    sp.set_defaults(func=_cmd_simulate)

    rp = sub.add_parser("reproduce", help="run the paper's experiments and write out/")
    rp.add_argument("--out", default="out", help="output folder (default out/)")
    rp.add_argument("--quick", action="store_true", help="coarser grids, shorter runs (CI)")
    rp.add_argument("--json", action="store_true", help="print key numbers as JSON")
    rp.add_argument("--only", default=None, help="comma-separated stages (fig2,fig3,fig4,fig5,pick_place,"
                    "convergence,transfer,videos); default all")
    rp.add_argument("--workers", type=int, default=None,
                    help="processes: 1 runs the stages one after the other (undisturbed timings for fig3's "
                         "cost); 2 (the default on two or more cores) runs convergence and transfer beside "
                         "the others")
    rp.set_defaults(func=_cmd_reproduce)
    ep = sub.add_parser("equilibria", help="zero-dynamics equilibria map and blue-sky angle", epilog=schema,
                        formatter_class=raw)
    ep.add_argument("--model", default=None, help=f"{models}; default CP (or the scenario's)")
    _add_params(ep, what="the rod")
    ep.add_argument("--scenario", default=None, help="take the model and [params] of this scenario (name or path)")
    ep.add_argument("--dm", type=float, default=None,
                    help="payload at the tip [kg] (default: the rod's own, params.dm, e.g. --param dm=0.1)")
    ep.add_argument("--theta-rd", type=float, default=None, help="also list the equilibria at this angle [rad]")
    ep.add_argument("--out", default="out", help="output folder (default out/)")
    ep.add_argument("--json", action="store_true", help="print key numbers as JSON")
    ep.set_defaults(func=_cmd_equilibria)

    pp = sub.add_parser("pick-place", help="plan and simulate the snap pick and place (a scenario file)",
                        epilog=schema, formatter_class=raw)
    pp.add_argument("scenario", nargs="?", default="pick_place", help="scenario name or TOML path")
    pp.add_argument("--model", default="CP", help=f"{models}; default CP")
    _add_params(pp, what="the rod (overrides the scenario's [params])")
    pp.add_argument("--out", default="out", help="output folder (default out/)")
    pp.add_argument("--json", action="store_true", help="print key numbers as JSON")
    pp.set_defaults(func=_cmd_pick_place)

    rn = sub.add_parser("render", help="render stored trajectories (.npz) side by side to mp4 (EGL)",
                        description="Draw each trajectory as what was simulated: CP and SP from their "
                        "coordinates in the model's own order and basis, the MuJoCo chain from its joint "
                        "angles; model, n, basis and parameters are read from each file.")
    rn.add_argument("trajectory", nargs="+", help="trajectory .npz file(s) written by rsip (CP, SP or chain "
                    "runs); several are drawn side by side, left to right")
    all_models = " or ".join(model_names())
    rn.add_argument("--model", default=None,
                    help=f"check that the trajectories are runs of this model ({all_models}): one name for "
                    "all or one per file, comma-separated; default: the model each file records")
    rn.add_argument("--video", default="out/video.mp4", help="output mp4 path")
    # None: rsip.render.render_trajectories' defaults (rsip.render imports MuJoCo: not at start-up)
    lib = "default: rsip.render.render_trajectories'"
    rn.add_argument("--fps", type=float, default=None, help=f"frames per second ({lib})")
    rn.add_argument("--speed", type=float, default=None, help=f"playback speed ({lib})")
    rn.add_argument("--width", type=int, default=None, help=f"frame width [px], even ({lib})")
    rn.add_argument("--height", type=int, default=None, help=f"frame height [px], even ({lib})")
    rn.add_argument("--title", default=None, help="text in the top-left corner of every frame")
    _add_params(rn, what="the rod the files must have been simulated with (checked against the parameters each "
                "file records, refused where they differ; the drawing uses the recorded ones)")
    rn.add_argument("--json", action="store_true")
    rn.set_defaults(func=_cmd_render)

    mp = sub.add_parser("models", help="regenerate the MuJoCo chain and scene MJCF files")
    mp.add_argument("--out", default="models", help="folder (default models/)")
    mp.add_argument("--n-links", type=int, default=None,
                    help="links of the chain (default rsip.mujoco.chain.DEFAULT_N_LINKS)")
    mp.add_argument("--json", action="store_true")
    mp.set_defaults(func=_cmd_models)

    sw = sub.add_parser("sweep", help="run a parameter sweep (TOML) on local processes or a Dask cluster",
                        add_help=False)
    sw.set_defaults(func=None)
    bp = sub.add_parser("bench", help="print the benchmark table; write bench.json/bench.csv",
                        description="Print the benchmark table; write bench.json, bench.csv and bench.md. The "
                                    "peers' rows (PyElastica, SoRoMoX, jsrm) come only from a source checkout: "
                                    "when benchmarks/ lies beside the rsip package, rsip bench runs python -m "
                                    "benchmarks.peers.bench_peers there; otherwise their group is one row "
                                    "saying so.")
    bp.add_argument("--out", default="out", help="output folder (default out/)")
    bp.add_argument("--quick", action="store_true", help="tiny batch and a 2 s run (for tests)")
    bp.add_argument("--json", action="store_true", help="print the rows as JSON")
    bp.set_defaults(func=_cmd_bench)

    tp = sub.add_parser("transfer", help="run a design (controllers on a reference or plan) on a list of plants",
                        epilog=schema, formatter_class=raw)
    tp.add_argument("scenario", nargs="?", default="fig5_step",
                    help="scenario name or TOML path: the design model, reference or plan, gains, x0, t_final "
                         "(default fig5_step)")
    _add_params(tp, what="the design's rod (overrides the scenario's [params]; the plants are it with their "
                "spec's FIELD=VALUE)")
    tp.add_argument("--plants", default=None,
                    help="comma-separated plant specs KIND[:N][:FIELD=VALUE]..., e.g. "
                         f"CP,SP,chain:21,chain:41:J_r=0.01 (default {DEFAULT_TRANSFER_PLANTS}; with --samples "
                         f"one nominal plant, default {DEFAULT_MC_PLANT})")
    tp.add_argument("--controller", default=None,
                    help="comma-separated controllers: exact, paper, robust (default all available; with "
                         "--samples one, default robust)")
    tp.add_argument("--plan", default=None,
                    help="pick_place scenarios: comma-separated plans, model (made on the design model; the "
                         "default) and/or calibrated (re-made on each plant)")
    tp.add_argument("--t-final", type=float, default=None, help="end time [s] (default the scenario's)")
    tp.add_argument("--control-period", type=float, default=None,
                    help="zero-order hold of the controller output [s], a multiple of a chain's timestep; the "
                         "robust controller is built for it (default none: the plant's own)")
    from rsip.transfer.study import DEFAULT_TRACKING_TOL as tol

    tp.add_argument("--tracking-tol", type=float, default=tol,
                    help=f"[rad] a run is 'tracked' if it did not fail and its final base error is at most this "
                         f"(default {tol:g})")
    tp.add_argument("--samples", type=int, default=None,
                    help="a Monte Carlo study (rsip.transfer.monte_carlo): this many plants drawn from "
                         "--uncertainty, the design fixed; writes monte_carlo.json/.csv, the success-rate map "
                         "and the error distributions, and resumes from the samples already in --out")
    tp.add_argument("--uncertainty", default=None,
                    help="NAME=DIST,... over Params fields: LO..HI (uniform), +-P%% (uniform within P%% of the "
                         "nominal plant's value), +-X (uniform within X of it), ~P%% (normal, std P%% of it), "
                         "~X (normal, std X), KIND(P1,P2) (uniform, normal, lognormal: numpy's mean and sigma "
                         "of the log); e.g. 'J_r=0.005..0.02,k=+-10%%'; or a TOML file with a [monte_carlo] "
                         "table (samples, seed, uncertainty), as a sweep file has")
    tp.add_argument("--seed", type=int, default=None,
                    help="the Monte Carlo study's seed (default the TOML's, else 0): sample i draws from the i-th "
                         "child of numpy's SeedSequence(seed)")
    tp.add_argument("--workers", type=int, default=None,
                    help="local worker processes of a Monte Carlo study (default 1; the rows do not depend on it)")
    tp.add_argument("--out", default="out", help="output folder (default out/)")
    tp.add_argument("--json", action="store_true", help="print the rows as JSON (no progress lines)")
    tp.set_defaults(func=_cmd_transfer)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "sweep":
        # the sweep command owns its arguments (rsip.sweep.build_sweep_parser)
        from rsip.sweep import build_sweep_parser

        args = build_sweep_parser().parse_args(argv[1:])
        args.command, args.func = "sweep", _cmd_sweep
    else:
        args = build_parser().parse_args(argv)
    return _run_command(args)


if __name__ == "__main__":
    raise SystemExit(main())
