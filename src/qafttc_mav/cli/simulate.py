"""``qafttc-mav simulate``: plant and controllers in one process, no MAVLink."""

from __future__ import annotations

import signal
import time
from pathlib import Path

from .options import (RunStatus, add_seed_options, check_seed_range, controller_set_choices,
                      controller_sets, default_out, progress)


def _simulate_seed(task) -> tuple[dict, int]:
    """One seed of ``simulate``: fly, write its artefacts, return (metrics, number of runs).
    Module level, so that a process pool can run it; the same code runs serially."""
    from ..analysis.report import write_artefacts
    from ..sim.simulate import simulate_with_twins
    scenario, vcfg, ccfg, kinds, seed, out, tag = task
    report = progress if not tag else (lambda m: progress(f"{tag}{m}"))
    runs, twins = simulate_with_twins(scenario, vcfg, ccfg, kinds, seed, progress=report)
    return (write_artefacts(out, scenario.name, seed, runs, twins,
                            hover_input=vcfg.vehicle.hover_input), len(runs) + len(twins))


def cmd_simulate(args) -> int:
    from ..afttcs.controller import load_controller_config
    from ..params import load_vehicle_config
    from ..scenario import check_run_size, load_scenario, resolve_scenario_path

    check_seed_range(args)
    scenario = load_scenario(args.scenario)
    vcfg = load_vehicle_config(args.vehicle_config) if args.vehicle_config else load_vehicle_config()
    ccfg = (load_controller_config(args.controller_config) if args.controller_config
            else load_controller_config())
    check_run_size(scenario, vcfg.vehicle.dt_s, resolve_scenario_path(args.scenario))
    kinds = controller_sets()[args.controller]
    out = Path(args.out) if args.out else default_out(scenario.name)
    with RunStatus(out, getattr(args, "argv", None)):
        return _simulate(args, scenario, vcfg, ccfg, kinds, out)


def _simulate(args, scenario, vcfg, ccfg, kinds, out: Path) -> int:
    from ..analysis.metrics import format_table
    from ..analysis.report import seed_dir, write_artefacts, write_seeds_summary
    from ..sim.simulate import simulate_with_twins
    t0 = time.perf_counter()
    if args.seeds == 1:
        runs, twins = simulate_with_twins(scenario, vcfg, ccfg, kinds, args.seed,
                                          progress=progress)
        wall = time.perf_counter() - t0
        metrics = write_artefacts(out, scenario.name, args.seed, runs, twins,
                                  hover_input=vcfg.vehicle.hover_input)
        print(format_table(metrics))
        print(f"{len(runs) + len(twins)} runs of {scenario.duration_s:.0f} s in {wall:.1f} s wall; "
              f"artefacts in {out}")
        return 0
    seeds = list(range(args.seed, args.seed + args.seeds))
    tasks = [(scenario, vcfg, ccfg, kinds, s, seed_dir(out, s), f"seed {s}: ") for s in seeds]
    jobs = min(args.jobs, len(seeds))
    if jobs > 1:
        results = _map_in_pool(_simulate_seed, tasks, jobs)
    else:
        results = [_simulate_seed(t) for t in tasks]
    wall = time.perf_counter() - t0
    metrics = write_seeds_summary(out, scenario.name, [m for m, _ in results])
    print(format_table(metrics))
    n_runs = sum(n for _, n in results)
    print(f"{n_runs} runs of {scenario.duration_s:.0f} s ({len(seeds)} seeds, {jobs} job"
          f"{'s' if jobs > 1 else ''}) in {wall:.1f} s wall; artefacts in {out} "
          f"(per seed in {seed_dir(out, seeds[0]).name}/ ..)")
    return 0


def _pool_worker_init() -> None:
    # Ctrl-C reaches the whole foreground process group: the parent stops the workers
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _map_in_pool(fn, tasks: list, jobs: int) -> list:
    """``fn`` over ``tasks`` in ``jobs`` worker processes; on an error or an interrupt the
    workers are terminated at once (a plain ``with ProcessPoolExecutor`` waits for them)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_pool_worker_init)
    try:
        results = list(pool.map(fn, tasks))
    except BaseException:
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(1.0)
        raise
    pool.shutdown()
    return results


def add_parser(sub) -> None:
    s = sub.add_parser("simulate", help="plant and controller in one process (no MAVLink)")
    s.add_argument("scenario", help="scenario YAML, or a name in configs/scenarios (scenario2)")
    s.add_argument("--controller", choices=controller_set_choices(), default="both",
                   metavar="KIND", help="%(choices)s: one controller kind, both (afttcs and "
                   "mrac) or ablation (every kind); default %(default)s")
    s.add_argument("--out", help="output directory (default runs/<scenario>-<timestamp>)")
    add_seed_options(s, jobs=True)
    s.add_argument("--vehicle-config", help="vehicle YAML (default configs/qballx4.yaml)")
    s.add_argument("--controller-config", help="controller YAML (default configs/afttcs.yaml)")
    s.set_defaults(func=cmd_simulate)
