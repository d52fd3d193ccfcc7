"""Factorial studies: render -> estimate -> score for every combination of factors, on Dask.

A study file (TOML) names a base scene, fixed overrides, estimate options and
``[factors]`` lists; :func:`load_study` validates it (an unknown factor or an
empty range is a :class:`StudyError` naming it). :func:`run_study` runs each
case as one Dask task (a ``dask.distributed`` LocalCluster by default, processes
with one thread each, or an existing scheduler), each in its own case folder.

Resumability: a case runs in a temporary folder next to its final place; its
``case.json`` and then its completion marker ``done.json`` are written
atomically, and only then is the folder renamed to ``cases/<case_id>``. A
study killed at any moment therefore leaves complete cases and temporary
leftovers, never a half-finished case that looks done; a restart skips the
complete cases, deletes the leftovers and runs the rest. The results table is
rebuilt from the case records every time, so nothing is lost.

Code fingerprint: the case id hashes what a case *is* (scene and estimate options), not
the code that ran it. ``done.json`` therefore also records :func:`code_fingerprint`
(package version and a hash of every ``allsky_core`` and ``synth`` source file); on a
restart a finished case whose fingerprint differs from the current code's (or that has
none) is logged and run again, so a changed estimator never silently reuses stale results.
``ALLSKY_STUDY_FINGERPRINT`` pins the fingerprint (see :func:`run_study`).

Study file::

    name = "lens-comparison"
    description = "..."
    scene = "default"               # built-in scene name, or a path relative to this file
    [render]                        # render settings for every case (size, spp, max_depth, seed,
                                    # representation, cloud_optics, microphysics, denoise)
    size = 256
    [fixed]                         # dotted paths into the scene dict
    "sky.turbidity" = 3.0
    [estimate]                      # EstimateOptions
    method = "auto"
    [factors]                       # the sweep: every combination is one case
    projection = ["equidistant", "equisolid"]
    cloud_base_m = [500, 1000]
    [profiles.small]                # `--profile small`: replaces factor lists / settings
    factors = { cloud_base_m = [1000] }
    render = { size = 96 }
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import os
import re
import resource
import shutil
import sys
import time
import tomllib
import uuid
from pathlib import Path

from allsky_core import parallel
from allsky_core.errors import AllskyError
from synth.harness.factors import FACTORS, StudyError, apply_scene_factors, check_factor_values, set_dotted
from synth.paths import REPO_ROOT, STUDIES_DIR


#: Names inside a finished case folder.
DONE = "done.json"
CASE = "case.json"

#: Packages whose source files make up the code fingerprint of a finished case.
FINGERPRINT_PACKAGES = ("allsky_core", "synth")
#: Environment variable that pins the code fingerprint of a study run.
FINGERPRINT_ENV = "ALLSKY_STUDY_FINGERPRINT"

_TOP_KEYS = {"name", "description", "scene", "render", "fixed", "estimate", "factors", "profiles", "report"}
_RENDER_KEYS = {"size", "spp", "seed", "max_depth", "representation", "cloud_optics", "microphysics", "denoise"}
_ESTIMATE_KEYS = {"method", "segmentation", "zenith_max_deg", "compare_segmentations", "sun_exclusion_deg",
                  "sun_exclusion_location_deg", "partner_heading", "pair_heading"}


@dataclasses.dataclass(frozen=True)
class StudySpec:
    """A validated study.

    Parameters
    ----------
    name : str
        Study name (folder-safe) [-].
    description : str
        One paragraph for the report.
    scene : dict
        The base scene dict (structure of the scene TOML).
    scene_source : str
        Where the base scene came from.
    render : dict
        Render settings applied to every case (``render`` section of the scene).
    fixed : dict
        Dotted-path overrides applied to every case.
    estimate : dict
        :class:`~allsky_core.pipeline.estimate.EstimateOptions` fields for every case.
    factors : dict
        ``{factor: [values...]}`` in file order; every combination is one case.
    profile : str or None
        Profile applied on load.
    report : dict
        Report settings (``x`` factors for plots).
    """

    name: str
    description: str
    scene: dict
    scene_source: str
    render: dict
    fixed: dict
    estimate: dict
    factors: dict
    profile: str | None = None
    report: dict = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def n_cases(self) -> int:
        n = 1
        for v in self.factors.values():
            n *= len(v)
        return n


@dataclasses.dataclass(frozen=True)
class Case:
    """One combination of factor values."""

    index: int
    case_id: str
    values: dict
    scene: dict
    estimate: dict


@dataclasses.dataclass(frozen=True)
class StudyResult:
    """What :func:`run_study` did.

    ``n_stale``: finished cases whose code fingerprint differed from the current code's
    (they are run again, and counted in ``n_run``, unless ``rerun_stale`` was False).
    """

    out_dir: Path
    n_cases: int
    n_skipped: int
    n_run: int
    n_failed: int
    n_errors: int
    results_csv: Path
    report: Path | None
    wall_s: float
    errors: tuple = ()
    n_stale: int = 0
    fingerprint: str | None = None


def code_fingerprint(packages=FINGERPRINT_PACKAGES, root: Path | None = None) -> str:
    """Fingerprint of the code a case runs: ``"<version>+<sha1[:16]>"``.

    The SHA-1 covers the relative path and the bytes of every ``*.py`` file under each
    package folder (sorted, ``__pycache__`` excluded), so any edit of an estimator, the
    renderer or the harness changes it; comments and docstrings count too (a cheap,
    conservative rule: a needless re-run costs time, a missed one costs honesty).

    Parameters
    ----------
    packages : sequence of str
        Package folder names under ``root`` [-].
    root : path, optional
        Folder holding the packages (default: the repository root) [-].

    Raises
    ------
    StudyError
        A package folder does not exist.
    """
    root = Path(root) if root is not None else REPO_ROOT
    h = hashlib.sha1()
    for pkg in packages:
        d = root / pkg
        if not d.is_dir():
            raise StudyError(f"code_fingerprint: package folder {d} not found; expected one of {list(packages)}")
        for f in sorted(p for p in d.rglob("*.py") if "__pycache__" not in p.parts):
            h.update(f.relative_to(root).as_posix().encode() + b"\0")
            h.update(f.read_bytes())
            h.update(b"\0")
    try:
        from importlib.metadata import PackageNotFoundError, version  # noqa: PLC0415

        ver = version("allsky")
    except PackageNotFoundError:
        ver = "0"
    return f"{ver}+{h.hexdigest()[:16]}"


def resolve_study_path(source) -> Path:
    """Path of a study file, or of the built-in ``scenes/studies/<name>.toml``."""
    p = Path(source)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise StudyError(f"{p}: study file not found")
        return p
    builtin = STUDIES_DIR / f"{source}.toml"
    if builtin.is_file():
        return builtin
    avail = sorted(x.stem for x in STUDIES_DIR.glob("*.toml"))
    raise StudyError(f"study {str(source)!r}: no such file and no built-in study of that name (built-in: {avail})")


def _check_table(d, where: str, allowed: set | None = None) -> dict:
    if d is None:
        return {}
    if not isinstance(d, dict):
        raise StudyError(f"{where}: expected a table, got {type(d).__name__}")
    if allowed is not None:
        unknown = sorted(set(d) - allowed)
        if unknown:
            raise StudyError(f"{where}: unknown key(s) {unknown}; expected some of {sorted(allowed)}")
    return dict(d)


def _check_factors(factors: dict, where: str) -> dict:
    out = {}
    for name, values in factors.items():
        if name not in FACTORS:
            raise StudyError(f"{where}: unknown factor {name!r}; known factors: {', '.join(FACTORS)}")
        if not isinstance(values, list):
            raise StudyError(f"{where}.{name}: expected a list of values, got {values!r}")
        if len(values) == 0:
            raise StudyError(f"{where}.{name}: empty range; expected at least one value")
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
            raise StudyError(f"{where}.{name}: repeated values in {values!r}")
        check_factor_values(name, values, where)
        out[name] = list(values)
    return out


def _load_base_scene(scene, study_path: Path | None):
    from synth.scene import read_scene_dict  # noqa: PLC0415

    if isinstance(scene, dict):
        return copy.deepcopy(scene), "inline scene"
    if not isinstance(scene, str):
        raise StudyError(f"scene: expected a scene name, a path or a table, got {scene!r}")
    if study_path is not None:
        rel = (study_path.parent / scene)
        if rel.suffix == ".toml" and rel.is_file():
            scene = str(rel)
    try:
        d, origin = read_scene_dict(scene)
    except AllskyError as exc:
        raise StudyError(f"{study_path or 'study'}: scene: {exc}") from None
    return d, origin


def parse_study(doc: dict, *, study_path: Path | None = None, profile: str | None = None) -> StudySpec:
    """Validate a study dict (the parsed TOML); see the module docstring for its layout.

    Raises
    ------
    StudyError
        Unknown key, unknown factor, empty or non-list range, unknown profile, unknown
        estimate option, or a scene that does not load.
    """
    where = str(study_path) if study_path else "study"
    doc = _check_table(doc, where, _TOP_KEYS)
    if profile is not None:
        profiles = _check_table(doc.get("profiles"), f"{where}: profiles")
        if profile not in profiles:
            raise StudyError(f"{where}: unknown profile {profile!r}; available: {sorted(profiles) or 'none'}")
        prof = _check_table(profiles[profile], f"{where}: profiles.{profile}",
                            {"factors", "render", "fixed", "estimate", "description"})
        _check_factors(_check_table(prof.get("factors"), f"{where}: profiles.{profile}.factors"),
                       f"{where}: profiles.{profile}.factors")
        doc = copy.deepcopy(doc)
        for key in ("factors", "render", "fixed", "estimate"):
            if key in prof:
                merged = dict(doc.get(key) or {})
                merged.update(prof[key])
                doc[key] = merged
    name = doc.get("name")
    from allsky_core.validation import NAME_PATTERN  # noqa: PLC0415

    if not isinstance(name, str) or not re.fullmatch(NAME_PATTERN, name):
        raise StudyError(f"{where}: name: {name!r}: expected a folder-safe study name (letters, digits, '_' and "
                         "'-', starting with a letter or digit)")
    if "scene" not in doc:
        raise StudyError(f"{where}: scene: missing; expected a base scene name or path")
    factors = _check_factors(_check_table(doc.get("factors"), f"{where}: factors"), f"{where}: factors")
    if not factors:
        raise StudyError(f"{where}: factors: empty; expected at least one factor to sweep")
    render = _check_table(doc.get("render"), f"{where}: render", _RENDER_KEYS)
    fixed = _check_table(doc.get("fixed"), f"{where}: fixed")
    estimate = _check_table(doc.get("estimate"), f"{where}: estimate", _ESTIMATE_KEYS)
    from allsky_core.pipeline import EstimateOptions  # noqa: PLC0415

    for k, vals in factors.items():
        if FACTORS[k].target == "estimate":
            for v in vals:
                try:
                    EstimateOptions.from_dict({**estimate, k: v})
                except AllskyError as exc:
                    raise StudyError(f"{where}: factors.{k}: {exc}") from None
    try:
        EstimateOptions.from_dict(estimate)
    except AllskyError as exc:
        raise StudyError(f"{where}: estimate: {exc}") from None
    scene, origin = _load_base_scene(doc["scene"], study_path)
    report = _check_table(doc.get("report"), f"{where}: report")
    spec = StudySpec(name=name, description=str(doc.get("description", "")), scene=scene, scene_source=origin,
                     render=render, fixed=fixed, estimate=estimate, factors=factors, profile=profile,
                     report=report)
    check_cases(spec, where)
    return spec


def check_cases(spec: StudySpec, where: str = "study") -> None:
    """Build and validate the scene of every case before anything runs (a bad value fails the study
    at once, naming the case, instead of failing every case after its render)."""
    from synth.scene import load_scene  # noqa: PLC0415

    names = list(spec.factors)
    for combo in itertools.product(*(spec.factors[n] for n in names)):
        values = dict(zip(names, combo))
        label = ", ".join(f"{k}={v!r}" for k, v in values.items())
        try:
            scene = case_scene(spec, values)
        except AllskyError as exc:
            raise StudyError(f"{where}: case {label}: {exc}") from None
        except (TypeError, ValueError, KeyError, AttributeError, IndexError) as exc:
            raise StudyError(f"{where}: case {label}: the scene cannot take these values "
                             f"({type(exc).__name__}: {exc})") from None
        try:
            load_scene(scene)
        except AllskyError as exc:
            raise StudyError(f"{where}: case {label}: {exc}") from None


def load_study(source, profile: str | None = None) -> StudySpec:
    """Read and validate a study file or built-in study name."""
    path = resolve_study_path(source)
    from allsky_core.validation import read_toml_file  # noqa: PLC0415

    try:
        doc = read_toml_file(path, what="study file")
    except AllskyError as exc:
        raise StudyError(str(exc)) from None
    return parse_study(doc, study_path=path, profile=profile)


def _short(v) -> str:
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    s = re.sub(r"[^A-Za-z0-9.]+", "", str(v))
    return s[:12] or "x"


_ABBREV = {"projection": "", "cloud_base_m": "z", "baseline_m": "b", "heading_deg": "h", "tilt_deg": "t",
           "seed": "s", "fov_deg": "fov", "noise": "n", "size": "px", "method": "", "segmentation": "",
           "spp": "spp", "tilt_azimuth_deg": "ta", "representation": "", "tilt_stations": "ts",
           "partner_heading": "ph", "pair_heading": "pair", "random_layout": "rl"}


def case_scene(spec: StudySpec, values: dict) -> dict:
    """The scene dict of one case: base scene, render settings, fixed overrides, then the factors."""
    scene = copy.deepcopy(spec.scene)
    if spec.render:
        scene.setdefault("render", {}).update(copy.deepcopy(spec.render))
    for k, v in spec.fixed.items():
        set_dotted(scene, k, v)
    return apply_scene_factors(scene, values)


def expand_cases(spec: StudySpec) -> list:
    """Every combination of factor values, as :class:`Case` objects with stable ids.

    The id is a readable slug of the values plus a hash of the whole resolved case
    (scene dict and estimate options), so editing the study invalidates exactly
    the cases it changes.
    """
    names = list(spec.factors)
    cases = []
    for i, combo in enumerate(itertools.product(*(spec.factors[n] for n in names))):
        values = dict(zip(names, combo))
        scene = case_scene(spec, values)
        estimate = dict(spec.estimate)
        for n, v in values.items():
            if FACTORS[n].target == "estimate":
                estimate[n] = v
        digest = hashlib.sha1(json.dumps({"scene": scene, "estimate": estimate}, sort_keys=True,
                                         default=str).encode()).hexdigest()[:8]
        slug = "-".join(f"{_ABBREV.get(n, n[:3])}{_short(v)}" for n, v in values.items())
        cases.append(Case(i, f"{slug}-{digest}", values, scene, estimate))
    return cases


# -- one case (runs on a Dask worker) -------------------------------------------------


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _apply_drjit_threads():
    n = os.environ.get("ALLSKY_DRJIT_THREADS")
    if not n:
        return None
    from synth.backend import init_mitsuba  # noqa: PLC0415

    init_mitsuba()
    import drjit  # noqa: PLC0415

    drjit.set_thread_count(int(n))
    return int(n)


def run_case(task: dict) -> dict:
    """Render, estimate and score one case in its own folder; returns the case record.

    ``task`` holds ``case_id``, ``case_dir``, ``scene`` (dict), ``estimate`` (dict),
    ``values`` and ``study``. A case whose scene or estimators fail with an
    :class:`AllskyError` is finished with ``status = "failed"`` and the reason; any
    other exception propagates (the case is not marked done and runs again next time).
    """
    from allsky_core.pipeline import EstimateOptions, estimate_scene  # noqa: PLC0415
    from allsky_core.pipeline.io import atomic_write_json, fsync_dir  # noqa: PLC0415
    from allsky_core.pipeline.observation import load_observation  # noqa: PLC0415
    from synth.harness.score import score_dir  # noqa: PLC0415

    final = Path(task["case_dir"])
    fingerprint = task.get("fingerprint")
    if (final / DONE).is_file() and (fingerprint is None or done_fingerprint(final) == fingerprint):
        return json.loads((final / CASE).read_text())
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".{final.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    tmp.mkdir()
    rec = {"case_id": task["case_id"], "index": task.get("index"), "study": task.get("study"),
           "values": task["values"], "estimate_options": task["estimate"], "status": "ok", "reason": None,
           "pid": os.getpid(), "host": os.uname().nodename, "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                                         time.gmtime())}
    timing = {}
    scores = []
    try:
        threads = _apply_drjit_threads()
        rec["drjit_threads"] = threads
        from synth.render import render_scene  # noqa: PLC0415
        from synth.scene import load_scene  # noqa: PLC0415

        t0 = time.perf_counter()
        scene = load_scene(task["scene"])
        render_dir = render_scene(scene, tmp / "render", progress=False)
        timing["render_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        obs = load_observation(render_dir)
        doc = estimate_scene(obs, EstimateOptions.from_dict(task["estimate"]))
        atomic_write_json(Path(render_dir) / "estimates.json", doc)
        timing["estimate_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        scores = score_dir(render_dir)
        timing["score_s"] = time.perf_counter() - t0
    except AllskyError as exc:
        rec["status"] = "failed"
        rec["reason"] = f"{type(exc).__name__}: {exc}"
    rec["timing_s"] = timing
    rec["peak_rss_mb"] = _peak_rss_mb()
    rec["scores"] = scores
    rec["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    rec["fingerprint"] = fingerprint
    atomic_write_json(tmp / CASE, rec)
    atomic_write_json(tmp / DONE, {"case_id": task["case_id"], "status": rec["status"],
                                    "finished_utc": rec["finished_utc"], "run": uuid.uuid4().hex,
                                    "fingerprint": fingerprint})
    old = None
    if final.exists():  # a stale finished case, or an incomplete leftover without a marker
        # moved aside first (atomic), so a kill never leaves a folder with a marker but no record
        old = final.parent / f".{final.name}.tmp-stale-{uuid.uuid4().hex[:6]}"
        os.rename(final, old)
    os.rename(tmp, final)
    fsync_dir(final.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return rec


# -- the client ---------------------------------------------------------------------


class StudyLock:
    """An exclusive lock on a study folder (a pid file; a dead owner's lock is taken over)."""

    def __init__(self, out_dir: Path):
        self.path = Path(out_dir) / ".study.lock"

    def __enter__(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                try:
                    pid = int(self.path.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and pid != os.getpid() and _pid_alive(pid):
                    raise StudyError(f"{self.path.parent}: another study (pid {pid}) is running in this folder")
                self.path.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as f:
                f.write(str(os.getpid()))
            return self
        raise StudyError(f"{self.path}: could not take the study lock")

    def __exit__(self, *exc):
        self.path.unlink(missing_ok=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie is dead for our purposes
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return True


def done_fingerprint(case_dir: Path) -> str | None:
    """The code fingerprint recorded in a finished case's ``done.json`` (None: none, or unreadable)."""
    try:
        fp = json.loads((Path(case_dir) / DONE).read_text()).get("fingerprint")
    except (OSError, ValueError, AttributeError):
        return None
    return fp if isinstance(fp, str) else None


def case_done(cases_dir: Path, case: Case, fingerprint: str | None = None) -> bool:
    """Whether a case is finished; with ``fingerprint``, finished by that code (see :func:`code_fingerprint`)."""
    d = cases_dir / case.case_id
    if not (d / DONE).is_file():
        return False
    return fingerprint is None or done_fingerprint(d) == fingerprint


def clean_leftovers(cases_dir: Path) -> int:
    """Delete temporary folders of cases that were interrupted; returns how many."""
    n = 0
    if cases_dir.is_dir():
        for p in cases_dir.iterdir():
            if p.name.startswith(".") and ".tmp-" in p.name and p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
                n += 1
            elif p.is_dir() and not (p / DONE).is_file():
                shutil.rmtree(p, ignore_errors=True)
                n += 1
    return n


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


#: Environment variables of the BLAS / OpenMP thread pools a LocalCluster's workers are given.
BLAS_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def drjit_threads_for(workers: int, cores: int | None = None) -> int:
    """Dr.Jit threads per worker so that ``workers`` processes do not oversubscribe ``cores``."""
    cores = cores or available_cores()
    return max(1, cores // max(1, workers))


def connect_scheduler(address: str, timeout_s: float = 5.0):
    """A ``distributed.Client`` on an existing scheduler; a dead address is a :class:`StudyError`."""
    from distributed import Client  # noqa: PLC0415

    t0 = time.monotonic()
    try:
        client = Client(address, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise StudyError(
            f"--scheduler {address}: no Dask scheduler answered within {timeout_s:g} s "
            f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None
    except Exception as exc:  # noqa: BLE001 (distributed raises several private error types here)
        if time.monotonic() - t0 >= timeout_s or "connect" in str(exc).lower():
            raise StudyError(f"--scheduler {address}: could not connect ({type(exc).__name__}: {exc})") from None
        raise
    return client


def _drjit_plugin(threads_by_host: dict, default: int):
    from distributed.diagnostics.plugin import WorkerPlugin  # noqa: PLC0415

    class DrJitThreads(WorkerPlugin):
        """Sets ``ALLSKY_DRJIT_THREADS`` on each worker (cores of its host // workers on it)."""

        name = "allsky-drjit-threads"

        def __init__(self, by_host, fallback):
            self.by_host, self.fallback = by_host, fallback

        def setup(self, worker):
            host = str(worker.address).split("://")[-1].rsplit(":", 1)[0]
            n = int(self.by_host.get(host, self.fallback))
            os.environ["ALLSKY_DRJIT_THREADS"] = str(n)
            if "drjit" in sys.modules:
                try:
                    sys.modules["drjit"].set_thread_count(n)
                except Exception:  # noqa: BLE001 (the variable applies at the next case)
                    pass

    return DrJitThreads(threads_by_host, default)


class _Runner:
    """Where cases run: in this process (workers = 0), a LocalCluster, or an existing scheduler."""

    def __init__(self, workers: int, scheduler: str | None, timeout_s: float = 5.0):
        self.workers, self.scheduler = workers, scheduler
        self.client = self.cluster = None
        self.threads = None
        if scheduler:
            self.client = connect_scheduler(scheduler, timeout_s)
            info = self.client.scheduler_info()
            hosts: dict = {}
            for addr, w in info.get("workers", {}).items():
                host = addr.split("://")[-1].rsplit(":", 1)[0]
                hosts[host] = hosts.get(host, 0) + int(w.get("nthreads", 1))
            by_host = {h: max(1, available_cores() // n) for h, n in hosts.items()}
            self.threads = by_host
            self.client.register_plugin(_drjit_plugin(by_host, 1))
        elif workers > 0:
            from distributed import Client, LocalCluster  # noqa: PLC0415

            n = drjit_threads_for(workers)
            self.threads = n
            env = {"ALLSKY_DRJIT_THREADS": str(n)}
            # the BLAS threads too (read when numpy loads in the worker), unless the caller set them:
            # two workers with two OpenBLAS threads each oversubscribe 2 cores, and small products'
            # thread hand-offs under load cost more than they compute (README, speed)
            env.update({k: os.environ.get(k, str(n)) for k in BLAS_THREAD_VARIABLES})
            try:  # probe libLLVM once here rather than once per worker
                from synth.backend import choose_variant, find_libllvm  # noqa: PLC0415

                if choose_variant().startswith("llvm"):
                    env["DRJIT_LIBLLVM_PATH"] = find_libllvm()
            except AllskyError:
                pass  # each worker reports the missing backend in its case record
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None, env=env, silence_logs=40)
            self.client = Client(self.cluster, set_as_default=False)
            self.client.register_plugin(_drjit_plugin({}, n))
        else:
            self.threads = drjit_threads_for(1)

    def run(self, tasks: list, on_done):
        if self.client is None:
            old = os.environ.get("ALLSKY_DRJIT_THREADS")
            os.environ["ALLSKY_DRJIT_THREADS"] = str(self.threads)
            try:
                for t in tasks:
                    try:
                        on_done(t, run_case(t), None)
                    except Exception as exc:  # noqa: BLE001
                        on_done(t, None, exc)
            finally:
                if old is None:
                    os.environ.pop("ALLSKY_DRJIT_THREADS", None)
            return
        parallel.run_on_client(self.client, run_case, tasks, on_done, key=lambda t: f"case-{t['case_id']}")

    def close(self):
        parallel.close(self.client, self.cluster)


def run_study(spec: StudySpec, out_dir, *, workers: int = 1, scheduler: str | None = None,
              progress: bool = True, scheduler_timeout_s: float = 5.0, report: bool = True,
              rerun_stale: bool = True, fingerprint: str | None = None) -> StudyResult:
    """Run (or resume) a study; returns a :class:`StudyResult`.

    Parameters
    ----------
    spec : StudySpec
        From :func:`load_study`.
    out_dir : path
        Study folder: ``cases/<case_id>/``, ``results.csv`` (and ``.parquet``), ``report.md``, figures.
    workers : int
        Local Dask worker processes (one thread each); 0 runs the cases in this process.
    scheduler : str, optional
        Address of an existing Dask scheduler (then ``workers`` is ignored).
    progress : bool
        Show a progress bar on the terminal.
    scheduler_timeout_s : float
        How long to wait for ``scheduler`` to answer [s].
    report : bool
        Write plots and the report.
    rerun_stale : bool
        Run finished cases again whose recorded code fingerprint differs from ``fingerprint``
        (default). False keeps them (each one is still logged as stale).
    fingerprint : str, optional
        Code fingerprint of this run (default: the environment variable
        ``ALLSKY_STUDY_FINGERPRINT`` when set, else :func:`code_fingerprint`). Pinning it
        reuses finished cases across code edits on purpose (tests on a working tree
        that others edit; a comment-only change).
    """
    from synth.harness.report import write_study_report  # noqa: PLC0415
    from synth.harness.results import rebuild_results  # noqa: PLC0415

    if workers < 0:
        raise StudyError(f"--workers: expected 0 or more, got {workers}")
    t_start = time.perf_counter()
    out = Path(out_dir)
    cases = expand_cases(spec)
    cases_dir = out / "cases"
    fingerprint = fingerprint or os.environ.get(FINGERPRINT_ENV) or code_fingerprint()
    pending, stale = [], []
    for c in cases:
        if not case_done(cases_dir, c):
            pending.append(c)
        elif done_fingerprint(cases_dir / c.case_id) != fingerprint:
            stale.append(c)
            old = done_fingerprint(cases_dir / c.case_id)
            print(f"case {c.case_id}: finished by code {old or '(no fingerprint)'}, current code is {fingerprint}: "
                  + ("running it again" if rerun_stale else "kept (rerun_stale=False)"), file=sys.stderr, flush=True)
            if rerun_stale:
                pending.append(c)
    pending.sort(key=lambda c: c.index)
    n_skipped = len(cases) - len(pending)
    errors, failed = [], [0]
    runner = _Runner(workers, scheduler, scheduler_timeout_s) if pending else None  # connect before writing
    try:
        with StudyLock(out):
            from allsky_core.pipeline.io import atomic_write_json  # noqa: PLC0415

            atomic_write_json(out / "study.json", spec.to_dict())
            clean_leftovers(cases_dir)
            where = (f"scheduler {scheduler}" if scheduler else
                     f"{workers} local worker(s), {runner.threads if runner else '-'} Dr.Jit thread(s) each"
                     if workers else "this process")
            n_rerun = len(stale) if rerun_stale else 0
            print(f"study {spec.name}: {len(cases)} cases, {n_skipped} already done, {len(pending)} to run"
                  + (f" ({n_rerun} of them finished by other code)" if n_rerun else "")
                  + f" on {where}; code {fingerprint}", file=sys.stderr, flush=True)
            if pending:
                tasks = [{"case_id": c.case_id, "index": c.index, "case_dir": str((cases_dir / c.case_id).resolve()),
                          "scene": c.scene, "estimate": c.estimate, "values": c.values, "study": spec.name,
                          "fingerprint": fingerprint}
                         for c in pending]
                bar = None
                if progress:
                    from tqdm import tqdm  # noqa: PLC0415

                    bar = tqdm(total=len(tasks), desc=spec.name, unit="case", file=sys.stderr, dynamic_ncols=True)

                def on_done(task, rec, exc):
                    if exc is not None:
                        errors.append((task["case_id"], f"{type(exc).__name__}: {exc}"))
                        msg = f"case {task['case_id']}: error {type(exc).__name__}: {exc}"
                        (bar.write(msg) if bar else print(msg, file=sys.stderr))
                    elif rec.get("status") != "ok":
                        failed[0] += 1
                    if bar:
                        bar.set_postfix(failed=failed[0], errors=len(errors))
                        bar.update(1)

                try:
                    runner.run(tasks, on_done)
                finally:
                    if bar:
                        bar.close()
            table_path = rebuild_results(out, cases)
            report_path = write_study_report(out, spec, cases) if report else None
    finally:
        if runner is not None:
            runner.close()
    return StudyResult(out, len(cases), n_skipped, len(pending) - len(errors), failed[0], len(errors),
                       table_path, report_path, time.perf_counter() - t_start, tuple(errors), len(stale),
                       fingerprint)
