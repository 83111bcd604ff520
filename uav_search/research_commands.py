"""`uav-search export-pomdp`, `solve-policy`, `reproduce` and `exact-optimum`: the article's
offline model and experiment, and the one setting whose optimum can be computed.

Nothing heavy is imported here: each handler imports its module when it runs.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

# Pure Python, no numba: the help texts state the model's own defaults.
from planner.config import ARTICLE_GRID, TEAM_COORDINATIONS, ModelConfig

logger = logging.getLogger(__name__)

MODEL_FLAGS = (
    # (flag, field, type, help); each flag's default is the model's (ModelConfig)
    ("--n", "n", int, "grid size: n x n offsets and n levels, odd"),
    ("--p-move", "p_move", float, "probability that a move executes as commanded"),
    ("--obs-accuracy", "obs_accuracy", float, "detector accuracy base O_A, 0.5..1"),
    ("--r-found", "r_found", float, "reward for reaching the target"),
    ("--r-out", "r_out", float, "reward for a move that would leave the bounds"),
    ("--discount", "discount", float, "discount gamma"),
)
# exact-optimum solves the one setting whose optimum is computable: exact moves and detector.
EXACT_MODEL_DEFAULTS = {"p_move": 1.0, "obs_accuracy": 1.0}


def _add_model_flags(parser: argparse.ArgumentParser,
                     defaults: dict[str, float] | None = None) -> None:
    defaults = defaults or {}
    for flag, field, kind, text in MODEL_FLAGS:
        default = defaults.get(field, getattr(ModelConfig, field))
        parser.add_argument(flag, dest=field, type=kind, default=None,
                            help=f"{text} (default {default:g})")
    parser.add_argument("--model", dest="model_json", default=None, metavar="JSON",
                        help='the model as the API\'s JSON object, e.g. \'{"n": 5}\' (flags override it)')


def _model_dict(args: argparse.Namespace) -> dict[str, Any]:
    data: dict[str, Any] = {}
    if args.model_json:
        try:
            data = json.loads(args.model_json)
        except json.JSONDecodeError as error:
            raise ValueError(f"--model: not JSON ({error.msg})") from None
        if not isinstance(data, dict):
            raise ValueError("--model: expected a JSON object")
    for _, field, _, _ in MODEL_FLAGS:
        value = getattr(args, field)
        if value is not None:
            data[field] = value
    data.setdefault("variant", "paper")
    return data


def _fail(message: str) -> int:
    print(f"uav-search: error: {message}", file=sys.stderr)
    return 2


# --- export-pomdp ----------------------------------------------------------------------------

def _export_pomdp(args: argparse.Namespace) -> int:
    from planner.config import ModelConfig
    from research.pomdp_export import build_tables, pomdp_lines, write_pomdp

    try:
        model = ModelConfig.from_dict(_model_dict(args))
        tables = build_tables(model, args.start)
    except ValueError as error:
        return _fail(str(error))
    if args.output == "-":
        for line in pomdp_lines(tables):
            sys.stdout.write(line + "\n")
        return 0
    try:
        path = write_pomdp(tables, args.output)
    except OSError as error:
        return _fail(f"output: cannot write {args.output}: {error.strerror or error}")
    print(f"wrote {path}: {tables.n_states} states, 7 actions, "
          f"{len(tables.observation_names)} observations, start {tables.start_mode}")
    return 0


# --- solve-policy ----------------------------------------------------------------------------

GRID_POLICY_NAME = "pm{p_move}-oa{obs_accuracy}.policy"


def _solve_policy(args: argparse.Namespace) -> int:
    import time

    from planner.config import ModelConfig
    from planner.point_based import PointBasedBound
    from planner.problem import SearchProblem
    from policy_io.sarsop import write_policy

    try:
        base = _model_dict(args)
        if args.article_grid:
            models = [ModelConfig.from_dict({**base, "n": 7, "p_move": p, "obs_accuracy": o})
                      for p in ARTICLE_GRID for o in ARTICLE_GRID]
        else:
            models = [ModelConfig.from_dict(base)]
        options = {"max_points": args.points, "max_vectors": args.points, "rounds": args.rounds,
                   "iterations": args.iterations, "seed": args.seed,
                   "look_points": not args.no_look_points}
        for model in models:
            if model.variant != "paper":
                raise ValueError("variant: solve-policy solves the paper variant only")
    except ValueError as error:
        return _fail(str(error))
    out = Path(args.output)
    if args.article_grid:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            return _fail(f"output: cannot make the folder {out}: {error.strerror or error}")
    for model in models:
        began = time.perf_counter()
        try:
            bound = PointBasedBound(SearchProblem(model), **options)
        except ValueError as error:
            return _fail(str(error))
        path = out / GRID_POLICY_NAME.format(p_move=f"{model.p_move:.2f}",
                                             obs_accuracy=f"{model.obs_accuracy:.2f}") \
            if args.article_grid else out
        try:
            write_policy(bound.as_alpha_vectors(), path, "search.pomdp")
        except OSError as error:
            return _fail(f"output: cannot write {path}: {error.strerror or error}")
        print(f"wrote {path}: p_move {model.p_move:g}, obs_accuracy {model.obs_accuracy:g}, "
              f"{int(bound.counts.sum())} vectors from {bound.n_points} belief points in "
              f"{time.perf_counter() - began:.1f} s; start value {bound.start_value():.3f}")
    return 0


# --- reproduce -------------------------------------------------------------------------------

def _floats(text: str, name: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{name}: {text!r} is not a comma-separated list of numbers") from None
    if not values:
        raise ValueError(f"{name}: empty list")
    return values


def command_line(args: argparse.Namespace, subcommand: str = "reproduce") -> str:
    """The command as the user typed it (for the report), or --command-line."""
    import shlex

    if args.command_line:
        return args.command_line
    argv = sys.argv[1:]
    if subcommand in argv:
        argv = argv[argv.index(subcommand) + 1:]
    return f"uav-search {subcommand} " + " ".join(shlex.quote(a) for a in argv)


def _open_store(store: Any, settings: Sequence[Any]) -> Any:
    """Load every setting's stored episodes (a mismatched or unreadable folder fails before
    any run) and take the folder's lock; `ValueError("--out: ...")` otherwise."""
    try:
        for setting in settings:
            store.load(setting)
        return store.lock()
    except (OSError, ValueError) as error:
        raise ValueError(f"--out: {error}") from error


def _reproduce(args: argparse.Namespace) -> int:
    import time

    from policy_io.vector_store import vector_dir_option
    from research import reproduce as sweep

    began = time.perf_counter()
    try:
        p_moves = _floats(args.p_move, "--p-move")
        obs_accuracies = _floats(args.obs_accuracy, "--obs-accuracy")
        algorithms = [a.strip() for a in args.policies.split(",") if a.strip()]
        known = ("pomcp", "heuristic", "random", "alpha-vectors")
        for algorithm in algorithms:
            if algorithm not in known:
                raise ValueError(f"--policies: {algorithm!r} is not one of {known}")
        if args.policy_files and "alpha-vectors" not in algorithms:
            algorithms.append("alpha-vectors")
        time_ms: list[float | None] = [] if args.time_ms == "none" else \
            list(_floats(args.time_ms, "--time-ms"))
        if args.episodes < 1:
            raise ValueError("--episodes: must be at least 1")
        pomcp_episodes: dict[float | None, int] = {}
        if args.pomcp_episodes is not None:
            counts = [int(v) for v in _floats(args.pomcp_episodes, "--pomcp-episodes")]
            budgets: list[float | None] = list(time_ms) or [None]
            if len(counts) == 1:
                counts = counts * len(budgets)
            if len(counts) != len(budgets) or min(counts) < 1:
                raise ValueError("--pomcp-episodes: one positive count, or one per --time-ms budget")
            pomcp_episodes = dict(zip(budgets, counts, strict=True))
        if args.workers is not None and args.workers < 1:
            raise ValueError("--workers: must be at least 1")
        if args.chunk is not None and args.chunk < 1:
            raise ValueError("--chunk: must be at least 1")
        if args.strip_episode < 0:
            raise ValueError("--strip-episode: must be at least 0")
        settings = sweep.build_settings(n=args.n, p_moves=p_moves, obs_accuracies=obs_accuracies,
                                        algorithms=algorithms, time_ms=time_ms,
                                        simulations=args.simulations, seed=args.seed,
                                        policy_files=args.policy_files, leaf=args.leaf)
    except ValueError as error:
        return _fail(str(error))

    def episodes(setting: sweep.Setting) -> int:
        if setting.planner["algorithm"] == "pomcp" and pomcp_episodes:
            return pomcp_episodes[setting.planner["time_ms"]]
        return args.episodes

    out = Path(args.out)
    try:
        vector_folder = vector_dir_option(args.vector_dir, out / "vectors")
    except ValueError as error:
        return _fail(str(error))
    store = sweep.ResultStore(out)
    try:
        lock = _open_store(store, settings)
    except ValueError as error:
        return _fail(str(error))
    try:
        return _run_and_report(args, settings, store, episodes, began, p_moves, obs_accuracies,
                               vector_folder)
    finally:
        lock.close()


def _run_and_report(args: argparse.Namespace, settings: list, store: Any, episodes: Any,
                    began: float, p_moves: list[float], obs_accuracies: list[float],
                    vector_folder: Path | None) -> int:
    import os
    import time

    from research import reproduce as sweep
    from research.report import averages_table, write_report

    out = store.folder
    if args.dry_run:
        workers = args.workers or os.cpu_count() or 1
        print("| policy | settings | episodes stored | episodes to run | s per episode (stored) "
              f"| estimated wall time on {workers} workers |")
        print("| --- | --- | --- | --- | --- | --- |")
        for row in sweep.plan(settings, episodes, store):
            per = row["seconds_per_episode"]
            estimate = "unknown (none stored yet)" if per is None else \
                f"{per * row['missing'] / workers / 60:.1f} min"
            print(f"| {row['label']} | {row['settings']} | {row['stored']} | {row['missing']} | "
                  f"{'n/a' if per is None else f'{per:.3f}'} | {estimate} |")
        return 0
    cluster_note = "in this process (--workers 1)"
    load_average = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    if not args.report_only:
        client = cluster = None
        try:
            if args.scheduler:
                from distributed import Client

                try:
                    client = Client(args.scheduler, timeout=f"{args.scheduler_timeout}s")
                except (OSError, TimeoutError, ValueError) as error:
                    return _fail(f"--scheduler: cannot reach {args.scheduler}: {error}")
                workers = len(client.scheduler_info()["workers"])
                cluster_note = f"Dask cluster at {args.scheduler} ({workers} workers)"
            elif (args.workers or os.cpu_count() or 1) > 1:
                from distributed import Client, LocalCluster

                workers = args.workers or os.cpu_count() or 1
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
                client = Client(cluster)
                cluster_note = f"Dask LocalCluster, {workers} worker processes, 1 thread each"
            try:
                ran = sweep.run_sweep(settings, episodes, store, client=client,
                                      chunk_size=args.chunk, progress=not args.no_progress,
                                      vector_dir=vector_folder)
            except sweep.SweepError as error:
                store.log_run(command_line(args), time.perf_counter() - began, error.ran,
                              cluster_note, load_average, failed=str(error))
                print(f"uav-search: error: {error}", file=sys.stderr)
                return 1
            if ran:
                store.log_run(command_line(args), time.perf_counter() - began, ran, cluster_note,
                              load_average)
        finally:
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
        logger.info("ran %d episodes", sum(ran.values()))
    results = []
    flown: dict[tuple[str, float, float], dict[int, dict]] = {}
    for setting in settings:
        records = store.load(setting)
        result = sweep.summarise_setting(setting, records, episodes(setting))
        if result is not None:
            results.append(result)
        flown[(setting.label, setting.p_move, setting.obs_accuracy)] = {
            i: record for i, record in records.items() if i < episodes(setting)}
    # Every policy against POMCP at 100 ms (else the first POMCP budget), on shared world seeds.
    searched = [r.label for r in results if r.label.startswith("pomcp")]
    reference = "pomcp@100ms" if "pomcp@100ms" in searched else (searched[0] if searched else None)
    paired = sweep.paired_results(flown, reference) if reference else []
    # A policy flown on fewer seeds, corrected by one flown on more (easy seed blocks).
    adjusted = sweep.best_seed_adjusted(flown)
    strip = None
    if not args.no_strip:
        candidates = [s for s in settings if s.p_move == 0.88 and s.obs_accuracy == 0.88] or settings
        order = {"pomcp": 0, "alpha-vectors": 1, "heuristic": 2, "random": 3}
        chosen = min(candidates, key=lambda s: order.get(s.planner["algorithm"], 9))
        strip = (chosen, args.strip_episode)
    pomcp_note = "" if args.pomcp_episodes is None else f", POMCP {args.pomcp_episodes}"
    report = Path(args.report) if args.report else out / "results.md"
    written = write_report(settings, results, out, report, p_moves=p_moves,
                           obs_accuracies=obs_accuracies, command=command_line(args),
                           strip=strip, runs=store.runs(), paired=paired, adjusted=adjusted,
                           episodes_note=f"{args.episodes} per setting{pomcp_note}; seed {args.seed}")
    print(averages_table(results, len(p_moves) * len(obs_accuracies)).markdown())
    print(f"\nwrote {len(written)} files; report {report}")
    return 0


# --- exact-optimum ---------------------------------------------------------------------------

EXACT_COMPARE = ("alpha-vectors", "pomcp", "heuristic", "random")


def _pomcp_fields(text: str | None) -> dict[str, Any]:
    if text is None:
        return {}
    try:
        fields = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"--pomcp: not JSON ({error.msg})") from None
    if not isinstance(fields, dict):
        raise ValueError("--pomcp: expected a JSON object of planner fields")
    for name in ("algorithm", "time_ms", "simulations"):
        if name in fields:
            raise ValueError(f"--pomcp: {name!r} is set by the command (use --simulations)")
    return fields


def _exact_optimum(args: argparse.Namespace) -> int:
    import time

    from planner.config import ModelConfig, PlannerConfig
    from policy_io.vector_store import kept_solves, vector_dir_option
    from research.exact import DeterministicOptimum, exact_policy_return, policy_episode

    try:
        data = {**EXACT_MODEL_DEFAULTS, **_model_dict(args)}
        model = ModelConfig.from_dict(data)
        compare = [a.strip() for a in args.compare.split(",") if a.strip()] \
            if args.compare.strip().lower() != "none" else []
        for algorithm in compare:
            if algorithm not in EXACT_COMPARE:
                raise ValueError(f"--compare: {algorithm!r} is not one of {EXACT_COMPARE}")
        if args.simulations < 1:
            raise ValueError("--simulations: must be at least 1")
        pomcp_fields = _pomcp_fields(args.pomcp)
        # Checked now, not after the solve: a bad field fails before a minute of solving.
        PlannerConfig(algorithm="pomcp", **{"simulations": args.simulations, "time_ms": None,
                                            **pomcp_fields})
        optimum = DeterministicOptimum(model, max_beliefs=args.max_beliefs)
        vector_folder = vector_dir_option(args.vector_dir, None)
    except ValueError as error:
        return _fail(str(error))
    began = time.perf_counter()
    converged = optimum.solve()
    solve_seconds = time.perf_counter() - began
    rows: dict[str, dict[str, Any]] = {
        "optimum" if converged else "upper bound (not converged)": {
            "mean": optimum.start_value, "per_level": optimum.start_values.tolist(),
            "seconds": solve_seconds}}
    for algorithm in compare:
        began = time.perf_counter()
        if algorithm == "alpha-vectors":
            from planner.alpha_vectors import AlphaVectorPolicy
            from planner.point_based import solved_bound

            with kept_solves(vector_folder):
                vectors = solved_bound(optimum.problem).as_alpha_vectors()
            planner = PlannerConfig(algorithm="alpha-vectors", policy_file="(the default solve)",
                                    time_ms=None, seed=args.seed)
            policy = AlphaVectorPolicy(model, planner, vectors=vectors)
        else:
            from planner.policy import make_policy

            fields: dict[str, Any] = {"time_ms": None, "seed": args.seed}
            if algorithm == "pomcp":
                fields.update({"simulations": args.simulations, **pomcp_fields})
            with kept_solves(vector_folder):
                policy = make_policy(model, PlannerConfig(algorithm=algorithm, **fields))
        mean, per_level = exact_policy_return(model, policy_episode(policy))
        extra = "".join(f", {k} {v}" for k, v in pomcp_fields.items())
        label = {"pomcp": f"pomcp ({args.simulations} simulations{extra})",
                 # A random policy's exact return is one seed's: another seed flies otherwise.
                 "random": f"random (seed {args.seed})"}.get(algorithm, algorithm)
        rows[label] = {"mean": mean, "per_level": per_level.tolist(),
                       "seconds": time.perf_counter() - began}
    result = {"model": model.to_dict(), "converged": converged,
              "beliefs_expanded": optimum.beliefs_expanded, "passes": optimum.passes,
              "start_weights": optimum.start_weights.tolist(), "returns": rows}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    levels = range(1, model.n + 1)
    print(f"paper variant, n = {model.n}, p_move = obs_accuracy = 1: every episode is one fixed "
          f"path, so each return below is exact (flown from all {model.n ** 3 - 1} start states)")
    print(f"ILAO* over {optimum.beliefs_expanded} beliefs, {optimum.passes} passes, "
          f"{solve_seconds:.1f} s: {'converged' if converged else 'NOT converged (an upper bound)'}")
    print()
    print("| policy | mean return | minus the optimum | " + " | ".join(f"start z = {z}" for z in levels)
          + " | seconds |")
    print("| --- " * (model.n + 4) + "|")
    best = optimum.start_value
    for label, row in rows.items():
        gap = "" if label == next(iter(rows)) else f"{row['mean'] - best:+.4f}"
        print(f"| {label} | {row['mean']:.4f} | {gap} | "
              + " | ".join(f"{v:.4f}" for v in row["per_level"]) + f" | {row['seconds']:.1f} |")
    return 0


# --- field-bench ---------------------------------------------------------------------------

DEFAULT_SCENARIOS = Path(__file__).resolve().parent.parent / "research" / "scenarios" / "field.toml"
FIELD_POLICIES = "lawnmower,lawnmower-look,prior-greedy,pos-greedy,heuristic,random"


def _field_bench(args: argparse.Namespace) -> int:
    import os
    import time

    from research import field_bench as bench
    from research import reproduce as sweep
    from research.field_report import markdown_table, write_report

    began = time.perf_counter()
    try:
        only = [n.strip() for n in args.only.split(",") if n.strip()] if args.only else None
        scenarios = bench.load_scenarios(args.scenarios, only)
        specs = [bench.parse_policy(p) for p in args.policies.split(",") if p.strip()]
        specs += [bench.parse_policy(p) for p in args.policy or []]
        if not specs:
            raise ValueError("--policies: no policy given")
        time_ms = None if args.time_ms in ("none", None) else _floats(args.time_ms, "--time-ms")[0]
        if time_ms is None and args.simulations is None and any(
                s.algorithm not in bench.UNBUDGETED for s in specs):
            raise ValueError("--time-ms: a search needs a budget: --time-ms, --simulations, or both")
        for name in ("episodes", "workers", "chunk", "search_episodes"):
            value = getattr(args, name)
            if value is not None and value < 1:
                raise ValueError(f"--{name.replace('_', '-')}: must be at least 1")
        settings = bench.build_settings(scenarios, specs, time_ms=time_ms,
                                        simulations=args.simulations, seed=args.seed,
                                        oracle=not args.no_oracle)
    except ValueError as error:
        return _fail(str(error))

    def episodes(setting: sweep.Setting) -> int:
        algorithm = setting.planner["algorithm"]
        searched = algorithm not in bench.UNBUDGETED and algorithm != bench.ORACLE
        return args.search_episodes if searched and args.search_episodes else args.episodes

    out = Path(args.out)
    store = sweep.ResultStore(out)
    command = command_line(args, "field-bench")
    try:
        lock = _open_store(store, settings)
    except ValueError as error:
        return _fail(str(error))
    try:
        if not args.report_only:
            client = cluster = None
            where = "in this process (--workers 1)"
            load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
            try:
                workers = args.workers or os.cpu_count() or 1
                if workers > 1:
                    from distributed import Client, LocalCluster

                    cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                           processes=True, dashboard_address=None)
                    client = Client(cluster)
                    where = f"Dask LocalCluster, {workers} worker processes, 1 thread each"
                try:
                    # A search takes seconds per episode: small tasks spread it (any search,
                    # not only pomcp, whose name `run_sweep`'s default knows).
                    searched = any(s.algorithm not in bench.UNBUDGETED for s in specs)
                    chunk = args.chunk or (4 if searched else None)
                    ran = sweep.run_sweep(settings, episodes, store, client=client,
                                          chunk_size=chunk, progress=not args.no_progress,
                                          runner=bench.run_field_chunk, desc="field-bench")
                except sweep.SweepError as error:
                    store.log_run(command, time.perf_counter() - began, error.ran, where, load,
                                  failed=str(error))
                    print(f"uav-search: error: {error}", file=sys.stderr)
                    return 1
                if ran:
                    store.log_run(command, time.perf_counter() - began, ran, where, load)
            finally:
                if client is not None:
                    client.close()
                if cluster is not None:
                    cluster.close()
        summaries = []
        curves: dict[str, dict] = {}
        by_name = {s.name: s for s in scenarios}
        for setting in settings:
            records = bench.stored_records(store, setting, episodes(setting))
            if not records:
                continue
            scenario = by_name[setting.extra_key["scenario"]]
            label = setting.label.split("/", 1)[1]
            summaries.append(bench.summarise_field(scenario.name, label, records,
                                                   scenario.max_steps, seed=args.seed))
            curves.setdefault(scenario.name, {})[label] = bench.success_curve(records,
                                                                               scenario.max_steps)
        report = Path(args.report) if args.report else out / "field-results.md"
        written = write_report(summaries, curves, scenarios, out, report, command, store.runs())
        print(markdown_table(summaries))
        print(f"\nwrote {len(written)} files; report {report}")
        return 0
    finally:
        lock.close()


def register(subparsers: argparse._SubParsersAction) -> None:
    export = subparsers.add_parser(
        "export-pomdp",
        help="write the paper model as a Cassandra .pomdp file (for SARSOP)",
        description="Write the paper variant of the search model, with any parameters, in the "
                    "Cassandra .pomdp format that SARSOP (pomdpsol) and other offline solvers "
                    "read. State i of the file is the planner's state i. The start: 'reveal' "
                    "(default) adds a state 'start' whose one step reveals the level, so the "
                    "policy is optimised for the agent's known start level; 'uniform' starts "
                    "uniform over all non-terminal states with the level unknown; a number k "
                    "starts uniform over the non-terminal offsets at level k.",
    )
    _add_model_flags(export)
    export.add_argument("--start", default="reveal", metavar="reveal|uniform|LEVEL",
                        help="how the known start level is modelled (default reveal)")
    export.add_argument("-o", "--output", required=True, metavar="PATH",
                        help="the .pomdp file to write ('-' for standard output)")
    export.set_defaults(func=_export_pomdp)

    solve = subparsers.add_parser(
        "solve-policy",
        help="solve the paper model offline (point-based) and write a SARSOP-format .policy",
        description="Solve the paper variant offline by point-based value iteration on its "
                    "levels (planner.point_based: Perseus over belief points flown from the "
                    "start) and write the alpha vectors as a SARSOP .policy file, which the "
                    "alpha-vectors algorithm flies (simulate, reproduce --policy-files, the "
                    "service). It stands in for the article's SARSOP policy, which is not "
                    "installable here; the vectors' value is a lower bound on the optimum.",
    )
    _add_model_flags(solve)
    solve.add_argument("--article-grid", action="store_true",
                       help=f"solve the 25 settings of the article (n = 7) into the folder -o, "
                            f"named {GRID_POLICY_NAME} (reproduce's --policy-files pattern)")
    solve.add_argument("--points", type=int, default=3000, help="belief points (default 3000)")
    solve.add_argument("--rounds", type=int, default=3, help="collection rounds (default 3)")
    solve.add_argument("--iterations", type=int, default=30,
                       help="Perseus stages per round (default 30)")
    solve.add_argument("--seed", type=int, default=0, help="fixes points and backups (default 0)")
    solve.add_argument("--no-look-points", action="store_true",
                       help="keep only the beliefs flown through, not also the two results of "
                            "a look from each (the policy then hardly ever looks)")
    solve.add_argument("-o", "--output", required=True, metavar="PATH",
                       help="the .policy file to write (a folder with --article-grid)")
    solve.set_defaults(func=_solve_policy)

    exact = subparsers.add_parser(
        "exact-optimum",
        help="the exact optimum at p_move = obs_accuracy = 1, and other policies against it",
        description="Solve the paper variant with exact moves and a perfect detector exactly "
                    "(research.exact: ILAO* over the finitely many beliefs, the MDP's value as "
                    "the optimistic heuristic) and fly the --compare policies from every start "
                    "state, so that each figure is an exact mean return, not an estimate. The "
                    "one setting of the article's grid where the optimum can be computed.")
    _add_model_flags(exact, EXACT_MODEL_DEFAULTS)
    exact.add_argument("--compare", default="alpha-vectors,heuristic",
                       help=f"comma-separated, flown from every start state: "
                            f"{', '.join(EXACT_COMPARE)}; or none (default alpha-vectors,heuristic)")
    exact.add_argument("--simulations", type=int, default=3000,
                       help="POMCP simulations per decision with --compare pomcp (default 3000)")
    exact.add_argument("--pomcp", default=None, metavar="JSON",
                       help='POMCP\'s other planner fields, e.g. \'{"guard": 8}\' (default: '
                            "its defaults)")
    exact.add_argument("--seed", type=int, default=0, help="policy seed (default 0)")
    exact.add_argument("--max-beliefs", type=int, default=1_000_000,
                       help="beliefs expanded at most (default 1,000,000; n = 7 needs about "
                            "175,000); short of convergence the figure is an upper bound")
    exact.add_argument("--vector-dir", default=None, metavar="DIR",
                       help="where the vectors of alpha-vectors and POMCP are kept (default none)")
    exact.add_argument("--json", action="store_true", help="print the figures as JSON")
    exact.set_defaults(func=_exact_optimum)

    rep = subparsers.add_parser(
        "reproduce",
        help="the article's experiment: 25 settings x policies, tables and figures",
        description="Run the article's experiment (n = 7 paper variant; p_move and obs_accuracy "
                    "each in " + ", ".join(f"{v:g}" for v in ARTICLE_GRID) + "; POMCP, heuristic, random, and "
                    "alpha-vectors with --policy-files) and write Markdown and CSV tables with "
                    "95% CIs beside the article's figures, and PNG figures. Results are kept "
                    "per setting in OUT/episodes: a rerun runs only missing episodes. Episodes "
                    "run on a Dask LocalCluster (one worker process per core) or on --scheduler.")
    rep.add_argument("--out", "-o", default="reproduce-results", help="output folder")
    rep.add_argument("--report", default=None,
                     help="the Markdown report to write (default OUT/results.md)")
    rep.add_argument("--episodes", "-e", type=int, default=1000, help="episodes per setting")
    rep.add_argument("--pomcp-episodes", default=None,
                     help="episodes per POMCP setting (default: --episodes); a comma list gives "
                          "one count per --time-ms budget, e.g. 200,30,3")
    rep.add_argument("--policies", default="pomcp,heuristic,random",
                     help="comma-separated: pomcp, heuristic, random, alpha-vectors")
    rep.add_argument("--time-ms", default="100",
                     help="POMCP budget per decision in ms; a comma list runs one POMCP per "
                          "budget (10,100,1000); 'none' with --simulations")
    rep.add_argument("--simulations", type=int, default=None,
                     help="POMCP simulations per decision (alone: deterministic results)")
    rep.add_argument("--leaf", default=None,
                     choices=("belief", "belief-tour", "mdp", "point-based", "rollout",
                              "rollout-policy"),
                     help="POMCP's leaf value (default: the model's, point-based at n = 7; "
                          "named in the label, e.g. pomcp-belief@100ms)")
    rep.add_argument("--policy-files", default=None, metavar="PATTERN",
                     help="SARSOP .policy per setting for alpha-vectors, e.g. "
                          "'policies/pm{p_move}-oa{obs_accuracy}.policy' (values as 0.88)")
    rep.add_argument("--n", type=int, default=7, help="grid size (default 7)")
    rep.add_argument("--p-move", default=",".join(f"{v:g}" for v in ARTICLE_GRID),
                     help="comma-separated p_move values")
    rep.add_argument("--obs-accuracy", default=",".join(f"{v:g}" for v in ARTICLE_GRID),
                     help="comma-separated obs_accuracy values")
    rep.add_argument("--seed", type=int, default=1, help="episode i uses world seed (seed, i)")
    rep.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                     help="run on an existing Dask cluster (its workers need uav-search installed)")
    rep.add_argument("--scheduler-timeout", type=float, default=20.0,
                     help="seconds to wait for --scheduler (default 20)")
    rep.add_argument("--workers", type=int, default=None,
                     help="LocalCluster worker processes (default: one per core; 1: in this process)")
    rep.add_argument("--chunk", type=int, default=None,
                     help="episodes per task (default 4 for POMCP, 100 otherwise)")
    rep.add_argument("--vector-dir", default=None, metavar="DIR",
                     help="where POMCP's solved vectors are kept, so that each setting is "
                          "solved once, not once per worker and run (default OUT/vectors; "
                          "'none': solve in every worker, keep nothing)")
    rep.add_argument("--dry-run", action="store_true",
                     help="run nothing: print what is stored, what is missing and an estimate "
                          "of the time from the stored episodes")
    rep.add_argument("--report-only", action="store_true",
                     help="run nothing: rebuild tables and figures from the stored episodes")
    rep.add_argument("--strip-episode", type=int, default=0,
                     help="episode shown in the belief strip (default 0)")
    rep.add_argument("--no-strip", action="store_true", help="no belief-evolution strip")
    rep.add_argument("--no-progress", action="store_true", help="no progress bar")
    rep.add_argument("--command-line", default=None, help=argparse.SUPPRESS)
    rep.set_defaults(func=_reproduce)

    field = subparsers.add_parser(
        "field-bench",
        help="the field benchmark: named scenarios x policies, the oracle, tables and figures",
        description="Fly policies on the named field scenarios of a scenario file (TOML or JSON: "
                    "research/scenarios/field.toml is the default; copy it and edit), with the "
                    "oracle that knows the target's cell, and write a Markdown and a CSV table "
                    "(mean, median, p90 steps with 95% CIs, share found within the flight "
                    "budget, discounted return, decision latency, simulations per decision) and "
                    "one PNG per scenario of the probability of success against steps. Results "
                    "are kept in OUT/episodes: a rerun runs only missing episodes. Episodes run "
                    "on a Dask LocalCluster (--workers).")
    field.add_argument("--scenarios", default=str(DEFAULT_SCENARIOS), metavar="FILE",
                       help="the scenario file (default research/scenarios/field.toml)")
    field.add_argument("--only", default=None, metavar="NAMES",
                       help="comma-separated scenario names (default: all of the file)")
    field.add_argument("--policies", default=FIELD_POLICIES, metavar="LIST",
                       help=f"comma-separated algorithm names (planner.config.ALGORITHMS; "
                            f"default {FIELD_POLICIES}); a search (pomcp, ...) takes "
                            "--time-ms/--simulations")
    field.add_argument("--policy", action="append", default=None, metavar="NAME[:JSON]",
                       help='one more policy with planner fields, e.g. \'pomcp:{"leaf": "rollout"}\' '
                            "(repeatable)")
    field.add_argument("--episodes", "-e", type=int, default=100,
                       help="episodes per scenario and policy (default 100)")
    field.add_argument("--search-episodes", type=int, default=None,
                       help="episodes for the searches (pomcp, ...; default --episodes)")
    field.add_argument("--time-ms", default="100",
                       help="a search's budget per decision in ms (default 100; 'none' with "
                            "--simulations)")
    field.add_argument("--simulations", type=int, default=None,
                       help="a search's simulations per decision (alone: deterministic results)")
    field.add_argument("--seed", type=int, default=1,
                       help="episode i uses world seed (seed, i) for every policy (default 1)")
    field.add_argument("--workers", type=int, default=None,
                       help="LocalCluster worker processes (default: one per core; 1: here)")
    field.add_argument("--chunk", type=int, default=None,
                       help="episodes per task (default 4 with a search among the policies, "
                            "else 100)")
    field.add_argument("--out", "-o", default="field-results", help="output folder")
    field.add_argument("--report", default=None,
                       help="the Markdown report (default OUT/field-results.md; its figures "
                            "go in a folder of its name beside it)")
    field.add_argument("--no-oracle", action="store_true", help="do not fly the oracle")
    field.add_argument("--report-only", action="store_true",
                       help="run nothing: rebuild tables and figures from stored episodes")
    field.add_argument("--no-progress", action="store_true", help="no progress bar")
    field.add_argument("--command-line", default=None, help=argparse.SUPPRESS)
    field.set_defaults(func=_field_bench)
    register_team(subparsers)


# --- team-bench ----------------------------------------------------------------------------

TEAM_POLICIES = "team-search,sector-lawnmower"


# team-bench's flags of the team planner's settings (each None: the planner's own).
TEAM_KNOBS = ("tour_horizon", "commit_margin", "sweeps", "yield_weight", "spare_looks",
              "balance", "lead", "alone_after_sighting", "planning_temper", "drone_tempers")


def _team_bench(args: argparse.Namespace) -> int:
    import os
    import time

    from research import field_bench as bench
    from research import team_bench as team
    from research.field_report import markdown_table, plot_success, write_csv
    from research.reproduce import ResultStore

    began = time.perf_counter()
    try:
        only = [n.strip() for n in args.only.split(",") if n.strip()]
        scenarios = bench.load_scenarios(args.scenarios, only or None)
        policies = [team.parse_team_policy(p) for p in args.policies.split(",") if p.strip()]
        if not policies:
            raise ValueError("--policies: no policy given")
        drones = []
        for text in args.drones.split(","):
            try:
                k = int(text)
            except ValueError:
                raise ValueError(f"--drones: {text!r} is not an integer") from None
            from planner.team import check_drones

            try:
                drones.append(check_drones(k))
            except ValueError as error:
                raise ValueError(f"--{error}") from None
        if args.episodes < 1:
            raise ValueError("--episodes: must be at least 1")
        time_ms = None if args.time_ms in ("none", None) else _floats(args.time_ms, "--time-ms")[0]
        if args.drone_tempers is not None:
            args.drone_tempers = tuple(_floats(args.drone_tempers, "--drone-tempers"))
        knobs = {name: getattr(args, name) for name in TEAM_KNOBS}
        try:
            # The planner's settings check every knob, whichever policies fly.
            team.team_search_settings(**knobs)
        except ValueError as error:
            name, _, reason = str(error).partition(": ")
            raise ValueError(f"--{name.replace('_', '-')}: {reason}") from None
        if args.drone_tempers is not None and drones != [len(args.drone_tempers)]:
            raise ValueError(f"--drone-tempers: {len(args.drone_tempers)} powers, one per drone, "
                             f"need --drones {len(args.drone_tempers)} alone")
        settings = [team.team_setting(s, p, k, time_ms=time_ms, seed=args.seed, noise=args.noise,
                                      **knobs)
                    for s in scenarios for p in policies for k in drones]
    except ValueError as error:
        return _fail(str(error))
    out = Path(args.out)
    store = ResultStore(out)
    command = command_line(args, "team-bench")
    try:
        lock = _open_store(store, settings)
    except ValueError as error:
        return _fail(str(error))
    try:
        if not args.report_only:
            def progress(setting: Any, index: int, record: dict) -> None:
                if not args.no_progress:
                    print(f"{setting.label} episode {index}: {record['steps']} rounds, "
                          f"found {record['found']}", file=sys.stderr, flush=True)

            load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
            try:
                ran = team.run_settings(store, settings, {s.name: s for s in scenarios},
                                        args.episodes, progress)
            except team.DeconflictionError as error:
                print(f"uav-search: error: the team's rule was broken: {error}", file=sys.stderr)
                return 1
            if ran:
                store.log_run(command, time.perf_counter() - began, ran,
                              "in this process", load)
        summaries = []
        curves: dict[str, dict] = {}
        extra = []
        for setting in settings:
            records = bench.stored_records(store, setting, args.episodes)
            if not records:
                continue
            scenario, label = setting.label.split("/", 1)
            max_steps = int(setting.model["max_steps"])
            summaries.append(bench.summarise_field(scenario, label, records, max_steps,
                                                   seed=args.seed))
            curves.setdefault(scenario, {})[label] = bench.success_curve(records, max_steps)
            # Episodes stored before `cut` was recorded say nothing about it.
            cut = (str(sum(r["cut"] for r in records)) if all("cut" in r for r in records)
                   else "n/a")
            extra.append((scenario, label, sum(r["refused"] for r in records),
                          sum(r["held"] for r in records), sum(r["steps"] for r in records), cut))
        report = Path(args.report) if args.report else out / "team-results.md"
        figures = report.parent / report.stem
        lines = [f"# Team benchmark\n\nCommand: `{command}`\n",
                 "Steps are decision rounds (every drone one action). A search not found within "
                 "the budget counts as max_steps (≥). Latency is a whole round's planning, all "
                 "drones. Medians' and p90s' intervals are seeded percentile bootstraps.\n",
                 "## Results\n", markdown_table(summaries), "\n## Against one drone and the "
                 "baseline\n", *team.ratio_rows(summaries),
                 "\n## Deconfliction\n",
                 "| scenario | policy | rounds | actions replaced | moves held by the rule | "
                 "drone decisions cut by the round's deadline |",
                 "| --- | --- | --- | --- | --- | --- |"]
        lines += [f"| {s} | {p} | {r} | {a} | {h} | {c} |" for s, p, a, h, r, c in extra]
        lines.append("\n## Probability of success\n")
        for name, by_label in curves.items():
            png = plot_success(name, by_label, figures / f"{name}.png", "team benchmark")
            lines.append(f"![{name}]({png.relative_to(report.parent).as_posix()})\n")
        write_csv(summaries, out / "team-results.csv")
        report.parent.mkdir(parents=True, exist_ok=True)
        report.write_text("\n".join(lines) + "\n", encoding="utf-8")
        print(markdown_table(summaries))
        print("\n".join(team.ratio_rows(summaries)))
        print(f"\nreport {report}")
        return 0
    finally:
        lock.close()


def register_team(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "team-bench",
        help="the team benchmark: k drones over one belief against fixed-sector coverage",
        description="Fly teams of drones (one belief, planned drone by drone) and the "
                    "fixed-sector lawnmower on the field benchmark's scenarios, in this "
                    "process, and write a Markdown report (mean, median, p90 rounds with 95% "
                    "CIs, share found, latency per round, the ratios to one drone and to the "
                    "baseline). Every round of every episode is checked: two drones in one "
                    "cell and level stops the run with an error. Results are kept in "
                    "OUT/episodes: a rerun runs only missing episodes.")
    parser.add_argument("--scenarios", default=str(DEFAULT_SCENARIOS), metavar="FILE",
                        help="the scenario file (default research/scenarios/field.toml)")
    parser.add_argument("--only", default=",".join(_team_default_only()), metavar="NAMES",
                        help="comma-separated scenario names (default "
                             f"{','.join(_team_default_only())})")
    parser.add_argument("--policies", default=TEAM_POLICIES, metavar="LIST",
                        help=f"comma-separated: team-search (arrival, or team-search:NAME "
                             f"with NAME one of {', '.join(TEAM_COORDINATIONS)}) and "
                             f"sector-lawnmower (default {TEAM_POLICIES})")
    parser.add_argument("--drones", default="1,2,4", metavar="LIST",
                        help="team sizes, each 1 to 4 (default 1,2,4)")
    parser.add_argument("--episodes", "-e", type=int, default=30,
                        help="episodes per scenario, policy and team size (default 30)")
    parser.add_argument("--time-ms", default="100",
                        help="the planning budget of a whole round, all drones, in ms (default "
                             "100; 'none': no limit)")
    parser.add_argument("--seed", type=int, default=1,
                        help="episode i uses world seed (seed, i) for every team (default 1)")
    parser.add_argument("--tour-horizon", type=int, default=None,
                        help="team-search: steps of a touring drone's intention taken as misses "
                             "by the others (the planner's own when not given)")
    parser.add_argument("--commit-margin", type=float, default=None,
                        help="team-search:arrival-commit: a drone keeps the look it flies to "
                             "while its value is within this share of the best (the planner's "
                             "own when not given)")
    parser.add_argument("--sweeps", type=int, default=None,
                        help="team-search:arrival-sweep: re-planning sweeps after the round's "
                             "first pass, as the budget allows (the planner's own when not given)")
    parser.add_argument("--yield-weight", type=float, default=None,
                        help="team-search, the arrival coordinations: the weight, in a drone's "
                             "view, of the cells another drone reaches sooner (1: none; the "
                             "planner's own when not given)")
    parser.add_argument("--spare-looks", type=int, default=None,
                        help="team-search, the arrival coordinations: of a drone's latest N "
                             "looks, the sightings keep their footprints out of that weight (0: "
                             "none; the planner's own when not given)")
    parser.add_argument("--balance", type=float, default=None,
                        help="team-search, the arrival coordinations: split the ground for "
                             "that weight so that each drone holds an equal share of the "
                             "belief raised to this power (0: off; the planner's own when "
                             "not given)")
    parser.add_argument("--lead", action="store_true", default=None,
                        help="team-search, the arrival coordinations: drone 0 plans as one "
                             "drone would, the others around it (the planner's own when not "
                             "given)")
    parser.add_argument("--alone-after-sighting", action="store_true", default=None,
                        help="team-search, the arrival coordinations: a drone whose looks "
                             "from one cell saw something plans as one drone would until that "
                             "is resolved (the planner's own when not given)")
    parser.add_argument("--planning-temper", type=float, default=None,
                        help="team-search: each drone's planner plans on the belief raised to "
                             "this power (field-search's planning_temper; its own when not "
                             "given)")
    # planner.team.WORLD_NOISE, spelled out: the parser is built without importing the planner.
    parser.add_argument("--noise", choices=("stream", "keyed"), default="stream",
                        help="the world's noise: keyed fixes each look's answer by its cell "
                             "and count and the target's walk by the round, for paired "
                             "comparisons of policies (default stream, the single-drone "
                             "model's draws in order)")
    parser.add_argument("--drone-tempers", default=None,
                        help="team-search: one planning temper per drone, in drone order, "
                             "e.g. 0.7,0.3 (every drone at --planning-temper when not given)")
    parser.add_argument("--out", "-o", default="team-results", help="output folder")
    parser.add_argument("--report", default=None,
                        help="the Markdown report (default OUT/team-results.md; its figures go "
                             "in a folder of its name beside it)")
    parser.add_argument("--report-only", action="store_true",
                        help="run nothing: rebuild the report from stored episodes")
    parser.add_argument("--no-progress", action="store_true", help="no line per episode")
    parser.add_argument("--command-line", default=None, help=argparse.SUPPRESS)
    parser.set_defaults(func=_team_bench)


def _team_default_only() -> tuple[str, ...]:
    # Literal here: the command line imports no research module to build its help.
    return ("41x41-dementia-static-centre", "41x41-dementia-walking-edge")
