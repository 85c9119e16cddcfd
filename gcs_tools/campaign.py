"""Campaigns: a TOML file, chunks of flights on Dask, one Parquet row per flight.

    python -m gcs_tools campaign FILE.toml [--out DIR] [--workers 2] [--scheduler tcp://HOST:8786]

The file (README "Campaigns"; ``examples/campaign_sweep.toml``)::

    [campaign]
    count = 200              # flights per sweep point
    duration_s = 60.0
    seed = 1
    chunk = 500              # flights per chunk: what one Dask task flies, vectorised (default 500)
    scenario = "goto"        # or "mission", with mission = "FILE.plan" (relative to this file)
    target_ned_m = [15.0, 20.0, -30.0]
    commander = "vectorised" # or "real": one real commander per vehicle
    arrival_radius_m = 0.5

    [dispersion]             # autopilot keeps its nominal model; these vary the truth
    mass_rel = 0.05
    wind_max_m_s = 3.0
    motor_fail_prob = 0.1    # ... with motor_fail_window_s = [10, 40], motor_fail_thrust_left = 0.0

    [params]                 # autopilot parameters for every flight
    CTL_HOLD_VEL = 1

    [sweep]                  # a grid (every combination) or random draws over named parameters
    mode = "grid"
    MPC_XY_CRUISE = [2.0, 5.0]

Each (sweep point, chunk) is one task; its seed is (campaign seed, point, chunk),
so the rows do not depend on what flies them: one worker, two, or a cluster.
Each finished chunk is written at once as ``DIR/chunks/pPPP-cCCCCC.parquet``
(written to a temporary name, then renamed); a campaign started again with the
same ``--out`` flies only the chunks that are missing. Dask retries a chunk
whose worker died. At the end: ``flights.parquet`` (every row, in order),
``summary.csv`` (per sweep point) and ``campaign.png``.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs_tools.batch import (
    CHUNK_FLIGHTS,
    BatchConfig,
    BatchResult,
    Dispersion,
    arrival_histogram,
    check_scenario,
    chunk_configs,
    hash_seed,
    run_batch,
)

CAMPAIGN_KEYS = {"count", "duration_s", "seed", "chunk", "scenario", "mission", "target_ned_m", "yaw_deg",
                 "commander", "arrival_radius_m", "arrival_tilt_deg", "arrival_speed_m_s"}
DISPERSION_KEYS = {f.name for f in dataclasses.fields(Dispersion)}
# the dispersions given as a range [low, high], and how the error names it
PAIRS = {"motor_fail_window_s": "[from_s, to_s]", "gust_window_s": "[from_s, to_s]",
         "sensor_noise_scale": "[low, high]"}
SECTIONS = {"campaign", "dispersion", "params", "sweep"}


class CampaignError(ValueError):
    """A campaign file that cannot be flown; the text names the field."""


@dataclass(frozen=True)
class Campaign:
    base: BatchConfig  # count, duration, seed, scenario, dispersion, fixed params
    points: tuple[dict[str, float], ...]  # the sweep: each point's parameter values ({} when no sweep)
    chunk: int = 100
    path: Path | None = None
    swept: tuple[str, ...] = field(default=())

    @property
    def flights(self) -> int:
        return self.base.n * len(self.points)


def _number(section: str, key: str, value, integer: bool = False):
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise CampaignError(f"[{section}] {key} must be a finite number, not {value!r}")
    if integer and value != int(value):
        raise CampaignError(f"[{section}] {key} must be a whole number, not {value!r}")
    return int(value) if integer else float(value)


def load_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign file; a :class:`CampaignError` names the first wrong field."""
    p = Path(path)
    try:
        doc = tomllib.loads(p.read_text())
    except OSError as e:
        raise CampaignError(f"{p}: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise CampaignError(f"{p}: not TOML: {e}") from None
    return parse_campaign(doc, p)


def parse_campaign(doc: dict, path: Path | None = None) -> Campaign:
    from autopilot.params import ParamError
    from autopilot.registry import build_registry

    for name in doc:
        if name not in SECTIONS:
            raise CampaignError(f"unknown section [{name}] (known: {', '.join(sorted(SECTIONS))})")
    c = doc.get("campaign")
    if not isinstance(c, dict):
        raise CampaignError("a campaign file needs a [campaign] section")
    for key in c:
        if key not in CAMPAIGN_KEYS:
            raise CampaignError(f"[campaign] unknown field {key!r} (known: {', '.join(sorted(CAMPAIGN_KEYS))})")
    count = _number("campaign", "count", c.get("count", 100), integer=True)
    duration = _number("campaign", "duration_s", c.get("duration_s", 60.0))
    seed = _number("campaign", "seed", c.get("seed", 0), integer=True)
    chunk = _number("campaign", "chunk", c.get("chunk", CHUNK_FLIGHTS), integer=True)
    if count < 1 or chunk < 1 or duration <= 0:
        raise CampaignError("[campaign] count and chunk must be at least 1, duration_s positive")
    scenario = c.get("scenario", "goto")
    if scenario not in ("goto", "mission"):
        raise CampaignError(f"[campaign] scenario must be \"goto\" or \"mission\", not {scenario!r}")
    commander = c.get("commander", "real" if scenario == "mission" else "vectorised")
    if commander not in ("vectorised", "real"):
        raise CampaignError(f"[campaign] commander must be \"vectorised\" or \"real\", not {commander!r}")
    extra: dict = {}
    if scenario == "mission":
        if "mission" not in c or not isinstance(c["mission"], str):
            raise CampaignError("[campaign] scenario \"mission\" needs mission = \"FILE.plan\" (or .waypoints)")
        from gcs_tools.connect import ToolError
        from gcs_tools.mission import read_mission

        plan = Path(c["mission"])
        if not plan.is_absolute() and path is not None:
            plan = path.parent / plan
        try:
            extra["mission"] = tuple(read_mission(plan).items)
        except ToolError as e:
            raise CampaignError(f"[campaign] mission: {e}") from None
        if commander != "real":
            raise CampaignError("[campaign] a mission is flown by the real commander: commander = \"real\"")
    target = c.get("target_ned_m", [15.0, 20.0, -30.0])
    if not isinstance(target, list) or len(target) != 3:
        raise CampaignError("[campaign] target_ned_m must be [north, east, down] in metres")
    target = tuple(_number("campaign", "target_ned_m", v) for v in target)

    d = doc.get("dispersion", {})
    disp: dict = {}
    for key, value in d.items():
        if key not in DISPERSION_KEYS:
            raise CampaignError(f"[dispersion] unknown field {key!r} (known: {', '.join(sorted(DISPERSION_KEYS))})")
        if key == "heading_random":
            if not isinstance(value, bool):
                raise CampaignError(f"[dispersion] heading_random must be true or false, not {value!r}")
            disp[key] = value
        elif key in PAIRS:
            what = PAIRS[key]
            if not isinstance(value, list) or len(value) != 2:
                raise CampaignError(f"[dispersion] {key} must be {what}")
            lo, hi = (_number("dispersion", key, v) for v in value)
            if not 0 <= lo <= hi:
                raise CampaignError(f"[dispersion] {key} must be {what}, the first no larger than the second, "
                                    "neither negative")
            disp[key] = (lo, hi)
        else:
            v = _number("dispersion", key, value)
            bounded = {"motor_fail_prob": 1.0, "motor_fail_thrust_left": 1.0, "gust_prob": 1.0,
                       "cg_offset_m": 0.1, "motor_tau_rel": 0.4}
            if v < 0 or v > bounded.get(key, math.inf):
                raise CampaignError(f"[dispersion] {key} = {v:g} is out of range (0..{bounded.get(key, 'inf')})")
            disp[key] = v

    registry = build_registry()

    def checked(section: str, name: str, value) -> float:
        try:
            return float(registry.set(name, _number(section, name, value)))
        except ParamError as e:
            raise CampaignError(f"[{section}] {e}") from None

    params = {name: checked("params", name, v) for name, v in doc.get("params", {}).items()}
    sweep = dict(doc.get("sweep", {}))
    mode = sweep.pop("mode", "grid")
    draws = sweep.pop("draws", None)
    if mode not in ("grid", "random"):
        raise CampaignError(f"[sweep] mode must be \"grid\" or \"random\", not {mode!r}")
    points: list[dict[str, float]] = [{}]
    if sweep:
        for name, values in sweep.items():
            if not isinstance(values, list) or not values:
                raise CampaignError(f"[sweep] {name} must be a list of values"
                                    + (" [low, high]" if mode == "random" else ""))
            for v in values:
                checked("sweep", name, v)
        if mode == "grid":
            names = list(sweep)
            points = [dict(zip(names, combo, strict=True)) for combo in itertools.product(*sweep.values())]
        else:
            n_draws = _number("sweep", "draws", draws if draws is not None else 10, integer=True)
            rng = np.random.default_rng([seed, 0x5EE9])
            points = []
            for _ in range(n_draws):
                point = {}
                for name, values in sweep.items():
                    if len(values) != 2:
                        raise CampaignError(f"[sweep] {name}: mode \"random\" wants [low, high]")
                    point[name] = checked("sweep", name, rng.uniform(float(values[0]), float(values[1])))
                points.append(point)
    yaw = math.radians(_number("campaign", "yaw_deg", c.get("yaw_deg", 0.0)))
    arrival = {"arrival_radius_m": _number("campaign", "arrival_radius_m", c.get("arrival_radius_m", 0.5))}
    if "arrival_tilt_deg" in c:
        arrival["arrival_tilt_rad"] = math.radians(_number("campaign", "arrival_tilt_deg", c["arrival_tilt_deg"]))
    if "arrival_speed_m_s" in c:
        arrival["arrival_speed_m_s"] = _number("campaign", "arrival_speed_m_s", c["arrival_speed_m_s"])
    base = BatchConfig(n=count, duration_s=duration, seed=seed, target_ned_m=target, yaw_rad=yaw,
                       dispersion=Dispersion(**disp), params=params, record_every=10 ** 9,
                       commander=commander, scenario=scenario, **extra, **arrival)
    try:  # a mission that cannot be flown, etc.: before any worker starts
        from mav6.vehicle import load_vehicle

        check_scenario(base, load_vehicle().n_rotors)
    except ValueError as e:
        raise CampaignError(f"[campaign] {e}") from None
    return Campaign(base, tuple(points), chunk, path, tuple(sweep))


# --- tasks ----------------------------------------------------------------------

@dataclass(frozen=True)
class Task:
    point: int
    chunk: int
    first_flight: int  # index of the chunk's first flight within its sweep point
    config: BatchConfig

    @property
    def name(self) -> str:
        return f"p{self.point:03d}-c{self.chunk:06d}"


def tasks(c: Campaign) -> list[Task]:
    out = []
    for p, values in enumerate(c.points):
        point_config = dataclasses.replace(c.base, params={**c.base.params, **values},
                                           seed=hash_seed(c.base.seed, p))
        for k, cfg in enumerate(chunk_configs(point_config, c.chunk)):
            out.append(Task(p, k, k * c.chunk, cfg))
    return out


def rows(task: Task, r: BatchResult, swept: tuple[str, ...]) -> dict[str, np.ndarray]:
    """One chunk's flights as columns: drawn inputs, then outcomes."""
    n = task.config.n
    cols: dict[str, np.ndarray] = {
        "point": np.full(n, task.point, dtype=np.int32),
        "flight": np.arange(task.first_flight, task.first_flight + n, dtype=np.int64),
        "chunk": np.full(n, task.chunk, dtype=np.int32),
    }
    for name in swept:
        cols[name] = np.full(n, task.config.params[name])
    cols |= {
        "mass_kg": r.mass_kg,
        "wind_n_m_s": r.wind_ned_m_s[:, 0], "wind_e_m_s": r.wind_ned_m_s[:, 1],
        "target_n_m": r.targets_ned_m[:, 0], "target_e_m": r.targets_ned_m[:, 1], "target_d_m": r.targets_ned_m[:, 2],
        "motor_fail_s": r.motor_fail_s,
        "cg_fwd_m": r.cg_offset_m[:, 0], "cg_right_m": r.cg_offset_m[:, 1], "motor_tau_s": r.motor_tau_s,
        "noise_scale": r.noise_scale, "gust_s": r.gust_s,
        "gust_n_m_s": r.gust_ned_m_s[:, 0], "gust_e_m_s": r.gust_ned_m_s[:, 1],
        "arrival_s": r.arrival_s, "final_error_m": r.final_error_m, "overshoot_m": r.overshoot_m,
        "worst_tilt_deg": r.worst_tilt_deg, "crashed": r.crashed, "success": r.success,
        "disarmed_s": r.disarmed_s, "motor_detected_s": r.motor_detected_s, "items_reached": r.items_reached,
        "failsafes": np.array([",".join(f) for f in r.failsafes], dtype=object), "energy_wh": r.energy_wh,
    }
    return cols


def fly_task(task: Task, swept: tuple[str, ...]) -> dict[str, np.ndarray]:
    """What a Dask worker runs: one chunk, vectorised."""
    return rows(task, run_batch(task.config), swept)


def _write_chunk(out_dir: Path, task: Task, cols: dict[str, np.ndarray]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    chunks = out_dir / "chunks"
    chunks.mkdir(parents=True, exist_ok=True)
    tmp = chunks / f".{task.name}.parquet.tmp"
    pq.write_table(pa.table(cols), tmp)
    tmp.replace(chunks / f"{task.name}.parquet")  # atomic: a chunk file is whole or absent


def done_chunks(out_dir: Path) -> set[str]:
    return {f.stem for f in (out_dir / "chunks").glob("p*-c*.parquet")} if (out_dir / "chunks").exists() else set()


# --- running --------------------------------------------------------------------

def run(c: Campaign, out_dir: Path, workers: int = 2, scheduler: str | None = None,
        show_progress: bool = True, say=print) -> Path:
    """Fly the campaign's missing chunks on Dask; write the results; returns flights.parquet."""
    from dask.distributed import Client, LocalCluster, as_completed

    out_dir.mkdir(parents=True, exist_ok=True)
    todo_all = tasks(c)
    have = done_chunks(out_dir)
    todo = [t for t in todo_all if t.name not in have]
    if have:
        say(f"resuming: {len(todo_all) - len(todo)} of {len(todo_all)} chunks already done, not flown again")
    if todo:
        cluster = None
        if scheduler is None:  # this machine's cores, one single-threaded worker process each
            import dask

            # the workers are forked from this process once it has loaded the flight kernels, so each
            # starts in 0.1 s instead of ~3 s of imports and kernel loading (bench/campaign.py)
            run_batch(dataclasses.replace(c.base, n=1, duration_s=0.02, motor_failures=()))
            # silence_logs=CRITICAL: a Ctrl-C closes the scheduler while a worker may be sending its
            # heartbeat, which distributed logs as an ERROR with a traceback on the terminal (seen in
            # full test runs on 2 vCPUs). Nothing of a campaign's is lost by it: a task's failure is
            # raised here by fut.result() (after its retries), and a worker that dies is KilledWorker.
            with dask.config.set({"distributed.worker.multiprocessing-method": "fork"}):
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.CRITICAL)
        client = Client(cluster if cluster is not None else scheduler)
        quiet = _DaskSyncInterruptFilter()
        logging.getLogger("tornado.application").addFilter(quiet)
        try:
            say(f"{len(todo)} chunks of up to {c.chunk} flights on "
                + (f"{workers} local workers" if cluster is not None else scheduler))
            futures = [client.submit(fly_task, t, c.swept, key=f"mav6-{t.name}-{t.config.seed}", retries=3,
                                     pure=False) for t in todo]
            by_key = {f.key: t for f, t in zip(futures, todo, strict=True)}
            progress = _bar(sum(t.config.n for t in todo)) if show_progress else None
            for fut in as_completed(futures):
                t = by_key[fut.key]
                _write_chunk(out_dir, t, fut.result())
                fut.release()  # nothing of a chunk stays in memory once it is on disk
                if progress is not None:
                    progress[0].update(progress[1], advance=t.config.n)
            if progress is not None:
                progress[0].stop()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
            logging.getLogger("tornado.application").removeFilter(quiet)
    return finish(c, out_dir, {t.name for t in todo_all})


class _DaskSyncInterruptFilter(logging.Filter):
    """Drops tornado's "Exception in callback ... sync.<locals> ..." records.

    A Ctrl-C that lands while ``distributed.utils.sync`` is handing a call to the client's event loop
    makes its ``cancel`` callback fail there (its future is not set yet). Tornado then logs that
    failure with a traceback, after our own one-line message. It is not an error of the campaign: the
    call was being given up anyway, and any real failure of a ``sync`` call is raised in the main
    thread, not logged here. Seen once in a full test run on a loaded 2-vCPU machine."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "sync.<locals>" not in record.getMessage()


def _bar(total: int):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(TextColumn("[bold]flights"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    bar.start()
    return bar, bar.add_task("campaign", total=total)


def finish(c: Campaign, out_dir: Path, names: set[str]) -> Path:
    """Every chunk's rows in order into flights.parquet, the summary per sweep point and the plots."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted(out_dir / "chunks" / f"{n}.parquet" for n in names)
    table = pa.concat_tables([pq.read_table(f) for f in files])
    pq.write_table(table, out_dir / "flights.parquet")
    summary = summarise(table, c)
    with open(out_dir / "summary.csv", "w") as f:
        f.write(",".join(summary[0]) + "\n")
        for row in summary[1:]:
            f.write(",".join(f"{v:.6g}" if isinstance(v, float) else str(v) for v in row) + "\n")
    plot(table, c, out_dir / "campaign.png")
    return out_dir / "flights.parquet"


def summarise(table, c: Campaign) -> list[list]:
    """One row per sweep point: its values, flights, success rate, arrival and error percentiles, energy."""
    cols = {k: table.column(k).to_numpy(zero_copy_only=False) for k in table.column_names}
    head = ["point", *c.swept, "flights", "success_rate", "crashed", "arrival_median_s", "arrival_p95_s",
            "final_error_median_m", "final_error_p95_m", "worst_tilt_max_deg", "energy_median_wh"]
    out: list[list] = [head]
    for p, values in enumerate(c.points):
        m = cols["point"] == p
        a = cols["arrival_s"][m]
        a = a[np.isfinite(a)]
        e = cols["final_error_m"][m]
        out.append([p, *(float(values[s]) for s in c.swept), int(m.sum()), float(cols["success"][m].mean()),
                    int(cols["crashed"][m].sum()), float(np.median(a)) if a.size else math.nan,
                    float(np.percentile(a, 95)) if a.size else math.nan, float(np.median(e)),
                    float(np.percentile(e, 95)), float(cols["worst_tilt_deg"][m].max()),
                    float(np.median(cols["energy_wh"][m]))])
    return out


def plot(table, c: Campaign, path: Path) -> None:
    """The final-error spread, success rate against each swept parameter, and the arrival times."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = {k: table.column(k).to_numpy(zero_copy_only=False) for k in table.column_names}
    panels = 2 + len(c.swept)
    fig, axes = plt.subplots(1, panels, figsize=(5 * panels, 4.2))
    ax = axes[0]
    wind = np.hypot(cols["wind_n_m_s"], cols["wind_e_m_s"])
    for p, values in enumerate(c.points):
        m = cols["point"] == p
        label = ", ".join(f"{k}={v:g}" for k, v in values.items()) or "all flights"
        ax.scatter(wind[m], np.maximum(cols["final_error_m"][m], 1e-3), s=6, alpha=0.6, label=label)
    ax.set_yscale("log")
    ax.set_xlabel("steady wind (m/s)")
    ax.set_ylabel("final error (m)")
    ax.set_title("spread: final error against the wind drawn")
    ax.legend(fontsize=8)
    for i, name in enumerate(c.swept):
        ax = axes[1 + i]
        xs = sorted({float(p[name]) for p in c.points})
        rate = [float(cols["success"][cols[name] == x].mean()) for x in xs]
        ax.plot(xs, rate, "o-")
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(name)
        ax.set_ylabel("success rate")
        ax.set_title(f"success against {name}")
    arrival_histogram(axes[-1], cols["arrival_s"])
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def cmd_campaign(args) -> int:
    """``gcs_tools campaign``: see ``--help``."""
    from rich.console import Console
    from rich.table import Table

    try:
        c = load_campaign(args.file)
    except CampaignError as e:
        print(f"gcs_tools: error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(args.file).with_suffix("")
    console = Console()
    try:
        flights = run(c, out, workers=args.workers, scheduler=args.scheduler, show_progress=not args.quiet,
                      say=lambda s: console.print(s))
    except KeyboardInterrupt:
        print(f"gcs_tools: campaign interrupted; the chunks written so far are in {out / 'chunks'}: "
              "start it again with the same --out to finish", file=sys.stderr)
        return 130
    except OSError as e:  # e.g. no scheduler at --scheduler
        print(f"gcs_tools: error: {e}", file=sys.stderr)
        return 1
    import pyarrow.parquet as pq

    summary = summarise(pq.read_table(flights), c)
    t = Table(title=f"{c.flights} flights: {len(c.points)} sweep point(s) × {c.base.n} (all columns: summary.csv)")
    head = summary[0]
    shown = ["point", *c.swept, "success_rate", "crashed", "arrival_median_s", "final_error_p95_m"]
    for h in shown:
        t.add_column(h.replace("_", " "), justify="right")
    for row in summary[1:]:
        cells = dict(zip(head, row, strict=True))
        t.add_row(*(f"{cells[h]:.3g}" if isinstance(cells[h], float) else str(cells[h]) for h in shown))
    console.print(t)
    console.print(f"rows: {flights}; summary: {out / 'summary.csv'}; plots: {out / 'campaign.png'}")
    return 0
