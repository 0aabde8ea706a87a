"""``train.precision=auto``: fp32 or bf16, whichever this machine trains faster, measured, not assumed.

Whether bf16 autocast beats fp32 on a CPU depends on the CPU, oneDNN and the model's size, and no flag read
from ``/proc/cpuinfo`` predicts it (docs/benchmarks.md has machines where it goes either way). So ``auto``
times the loop's own step (forward, backward, Adam) of the actual model at the actual input size and batch,
on the configured threads, in both precisions after warm-up, one step of each in turn so that a load that
comes and goes on a shared machine hits both alike, rates from the median step, and keeps fp32 (the
paper's) unless bf16 is at least ``BF16_MARGIN`` faster. On CUDA it is bf16 where the device supports it. A
probe taken at a load above the cores measures the neighbours too, and decides nothing: fp32 and
contiguous, the defaults.

``train.memory_format=auto`` reads the same probe, which times each precision with the encoder contiguous
and channels-last on the loop's own batches (decoded H x W x 3): which layout wins is the CPU's and
oneDNN's to say.

The decision enters the train artifact's key, so it is cached on disk under ``<paths.root>/.probes/``
(and in a per-user cache, :func:`machine_cache`, so a fresh root does not probe again), keyed by the CPU
model, its ISA flags, torch's version, the model, the input size, the batch and the threads: resolving a
key (``e2e-scale status``) probes at most once per machine, and the cache-hit path imports no torch. A
DDP run resolves with the single-process probe of its machine (the config's batch and threads), so every
rank and every ``status`` agree on the key; a node of another CPU kind (a login node, a GPU node) may
resolve differently, and then finds another key.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import hashlib
import json
import logging
import os
import statistics
import time
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from e2e_scale.training import hardware

log = logging.getLogger(__name__)

PROBE_DIR = ".probes"
BF16_MARGIN = 1.10  # bf16 must train this much faster than fp32 to be chosen [ratio]
PROBE_SECONDS = 2.0  # timed steps per precision, after warm-up, at least [s]
PROBE_WARMUP = 2  # untimed steps per precision (allocator, oneDNN kernel selection) [steps]
PROBE_MIN_STEPS = 5  # timed steps per precision, at least [steps]
PROBE_MAX_STEPS = 40  # timed steps per precision, at most [steps]
LAYOUT_MARGIN = 1.05  # channels_last must train this much faster than contiguous to be chosen [ratio]
PROBE_VERSION = 2  # 2: the encoder's memory layout is probed too (a cached decision without it is stale)
PRECISIONS = ("fp32", "bf16")
LAYOUTS = ("contiguous", "channels_last")
VARIANTS = tuple((p, fmt) for p in PRECISIONS for fmt in LAYOUTS)

_memo: dict[str, dict] = {}


def device_kind(device: str) -> str:
    """``cpu`` or ``cuda`` for ``train.device`` (auto: CUDA when torch sees one; no torch without a GPU)."""
    if device in ("cpu", "cuda"):
        return device
    if not hardware.may_have_gpu():
        return "cpu"
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def probe_size(cfg: DictConfig) -> list[int]:
    """[width, height] the model sees: train.image_width/height, else the front camera's own size (the
    source's cameras.parquet for real logs, the camera section for the synthetic world)."""
    w, h = cfg.train.image_width, cfg.train.image_height
    if w is not None and h is not None:
        return [int(w), int(h)]
    source = cfg.get("source")
    if source and (Path(source) / "cameras.parquet").exists():
        from e2e_scale.logs import io

        cams = io.read_table(Path(source), "cameras.parquet").set_index("camera")
        if "front" in cams.index:
            return [int(cams.at["front", "width"]), int(cams.at["front", "height"])]
    return [int(cfg.camera.width), int(cfg.camera.height)]


def probe_setup(cfg: DictConfig) -> dict:
    """What the probe runs (and what its cache is keyed by, with the machine): one process's step."""
    t = cfg.train
    return {
        "backbone": str(cfg.backbone.name),
        "cameras": list(cfg.cameras.views),
        "model": OmegaConf.to_container(cfg.model, resolve=True),
        "size": probe_size(cfg),
        "batch": int(t.micro_batch or t.batch_size),
        "threads": hardware.resolve_threads(t.threads, int(t.workers)),
    }


def decide(samples_per_s: dict[str, float], margin: float = BF16_MARGIN) -> str:
    """bf16 when it trains at least ``margin`` times as fast as fp32, else fp32 (the paper's)."""
    return "bf16" if samples_per_s["bf16"] >= margin * samples_per_s["fp32"] else "fp32"


def decide_layout(samples_per_s: dict[str, float], margin: float = LAYOUT_MARGIN) -> str:
    """channels_last when it trains at least ``margin`` times as fast as contiguous (PyTorch's default)."""
    fast = samples_per_s["channels_last"] >= margin * samples_per_s["contiguous"]
    return "channels_last" if fast else "contiguous"


def run_probe(setup: dict, device: str = "cpu", seconds: float = PROBE_SECONDS) -> dict:
    """Samples/s of the loop's step in fp32 and bf16 for ``setup`` (see :func:`probe_setup`), with the
    per-round figures and the load; torch's threads and RNG are left as they were."""
    import torch

    from e2e_scale.model.network import ModelSpec, TrajectoryModel
    from e2e_scale.training import loop

    m = setup["model"]
    spec = ModelSpec(
        backbone=setup["backbone"],
        cameras=tuple(setup["cameras"]),
        token_dim=int(m["token_dim"]),
        heads=int(m["heads"]),
        planner_width=int(m["planner_width"]),
        planner_layers=int(m["planner_layers"]),
        distance_bins_m=tuple(float(b) for b in m["distance_bins_m"]),
        output_scale_m=float(m["output_scale_m"]),
        prior=str(m["prior"]),
    )
    (w, h), b, dev = setup["size"], int(setup["batch"]), torch.device(device)
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(int(setup["threads"]))
    load_before = os.getloadavg()
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(0)
            gen = torch.Generator().manual_seed(0)
            batch = {
                # laid out as the loader's batches are: frames decoded H x W x 3, permuted to 3 x H x W
                "images": torch.randint(
                    0, 256, (b, len(spec.cameras), h, w, 3), dtype=torch.uint8, generator=gen
                ).permute(0, 1, 4, 2, 3),
                "action": torch.zeros(b, spec.action_dim),
                "kin": torch.rand(b, 3, generator=gen),
                "target": torch.rand(b, spec.waypoints, 2, generator=gen),
            }
            steps = {}
            for precision, layout in VARIANTS:
                model = TrajectoryModel(spec).to(dev).set_memory_format(layout).train()
                opt, sched = loop.make_optimizer(model, 1e-5, 10**6)
                settings = loop.FitSettings(batch_size=b, total_steps=10**6, lr=1e-5, precision=precision)
                steps[f"{precision}/{layout}"] = loop.make_step(model, opt, sched, settings, dev)
                for i in range(PROBE_WARMUP):
                    steps[f"{precision}/{layout}"](batch, i)
            # one step of each in turn: a load that comes and goes on a shared machine hits all alike,
            # and the median step ignores the steps it hit hardest
            times: dict[str, list[float]] = {v: [] for v in steps}
            while min(len(t) for t in times.values()) < PROBE_MIN_STEPS or (
                min(sum(t) for t in times.values()) < seconds
                and max(len(t) for t in times.values()) < PROBE_MAX_STEPS
            ):
                for variant, step in steps.items():
                    t0 = time.perf_counter()
                    step(batch, PROBE_WARMUP + len(times[variant]))
                    if dev.type == "cuda":
                        torch.cuda.synchronize(dev)
                    times[variant].append(time.perf_counter() - t0)
    finally:
        torch.set_num_threads(prev_threads)
    median = {v: statistics.median(t) for v, t in times.items()}
    rate = {v: round(b / median[v], 2) for v in times}  # from the median step
    layout = {p: decide_layout({fmt: rate[f"{p}/{fmt}"] for fmt in LAYOUTS}) for p in PRECISIONS}
    return {
        # each precision at its faster layout (what the loop runs); every variant's figures below
        "samples_per_s": {p: rate[f"{p}/{layout[p]}"] for p in PRECISIONS},
        "memory_format": layout,
        "variants_samples_per_s": rate,
        "samples_per_s_range": {v: [round(b / max(t), 2), round(b / min(t), 2)] for v, t in times.items()},
        "steps": {v: len(t) for v, t in times.items()},
        "seconds": {v: round(sum(t), 3) for v, t in times.items()},
        "load_before": [round(x, 2) for x in load_before],
        "load_after": [round(x, 2) for x in os.getloadavg()],
    }


def _cache_key(setup: dict, device: str) -> dict:
    flags = hardware.cpu_flags()
    return {
        "probe_version": PROBE_VERSION,
        "cpu_model": hardware.cpu_model(),
        "flags": flags,
        "onednn_max_isa": hardware.onednn_isa_cap(),  # a capped oneDNN is another machine to the probe
        "torch": hardware.torch_version(),
        "device": device,
        **setup,
    }


@contextlib.contextmanager
def _locked(path: Path):
    """An exclusive lock beside ``path``: parallel jobs on one machine probe once, the others read it
    (none where the folder cannot be written)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(path.with_suffix(".lock"), "w")  # noqa: SIM115 (closed below)
    except OSError:
        yield
        return
    with fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _read(path: Path, key: dict) -> dict | None:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    ok = doc.get("key") == key and doc.get("resolved") in PRECISIONS and doc.get("memory_format") in LAYOUTS
    return doc if ok else None


def _probe_cpu(setup: dict, key: dict, paths: list[Path]) -> dict:
    """The cached decision for ``key`` from the first of ``paths`` that has it (copied to the others),
    else a new probe written to all of them."""
    for path in paths:
        found = _read(path, key)
        if found is not None:
            _write([p for p in paths if p != path and _read(p, key) is None], found)
            return found
    log.info(
        "train.precision=auto: probing fp32 and bf16 on %s (%s, %dx%d, batch %d, %d thread(s))",
        key["cpu_model"],
        setup["backbone"],
        *setup["size"],
        setup["batch"],
        setup["threads"],
    )
    figures = run_probe(setup, "cpu")
    facts = hardware.machine_facts(setup["threads"], "cpu")
    rates = figures["samples_per_s"]
    by_precision = dict(figures["memory_format"])
    resolved = decide(rates)
    # a load above the cores means the probe timed the neighbours too (threads waiting on each other):
    # its ratios are noise, so it decides nothing and the defaults stand
    load = max(figures["load_before"][:1] + figures["load_after"][:1])
    loaded = load > facts["cores"]
    if loaded:
        resolved, by_precision = "fp32", dict.fromkeys(PRECISIONS, "contiguous")
    layout = by_precision[resolved]
    variants = figures["variants_samples_per_s"]
    other = "channels_last" if layout == "contiguous" else "contiguous"
    undecided = (
        f"probe taken at load {load:.2f} on {facts['cores']} core(s), too noisy to decide: kept fp32 and "
        "contiguous (the defaults); measured "
        if loaded
        else "probe: "
    )
    doc = {
        "key": key,
        "requested": "auto",
        "resolved": resolved,
        "memory_format": layout,
        "reason": (
            f"{undecided}bf16 {rates['bf16']:.1f} vs fp32 {rates['fp32']:.1f} samples/s "
            f"({rates['bf16'] / rates['fp32']:.2f}x; bf16 needs >= {BF16_MARGIN:.2f}x); {layout} "
            f"{variants[f'{resolved}/{layout}']:.1f} vs {other} {variants[f'{resolved}/{other}']:.1f}"
        ),
        "bf16_speedup": round(rates["bf16"] / rates["fp32"], 3),
        "loaded": bool(loaded),
        "margin": BF16_MARGIN,
        "layout_margin": LAYOUT_MARGIN,
        **{k: v for k, v in figures.items() if k != "memory_format"},
        "memory_format_by_precision": by_precision,
        "machine": facts,
        "size": setup["size"],
        "batch": setup["batch"],
        "threads": setup["threads"],
        "backbone": setup["backbone"],
        "cameras": len(setup["cameras"]),
        "probed_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
    }
    # a probe that shared the cores stays with this root: a later fresh root on a quiet machine probes again
    written = _write(paths[:1] if loaded else paths, doc)
    log.info(
        "train.precision=auto -> %s, memory format %s (%s)%s",
        resolved,
        layout,
        doc["reason"],
        f"; cached in {', '.join(map(str, written))}" if written else "",
    )
    return doc


def _write(paths: list[Path], doc: dict) -> list[Path]:
    """``doc`` into each of ``paths`` (temp file, rename); the ones that could be written."""
    written = []
    for path in paths:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
            tmp.write_text(json.dumps(doc, indent=2))
            os.replace(tmp, path)
            written.append(path)
        except OSError as err:  # a read-only root or home: this process keeps the decision in memory
            log.warning("train.precision=auto: cannot cache the probe in %s (%s)", path, err)
    return written


def machine_cache() -> Path | None:
    """The per-user probe cache beside the root's, so a new ``paths.root`` (every test, every fresh study)
    does not probe again: ``$E2E_SCALE_PROBE_CACHE`` (empty: none), else ``$XDG_CACHE_HOME/e2e-scale``
    or ``~/.cache/e2e-scale``."""
    env = os.environ.get("E2E_SCALE_PROBE_CACHE")
    if env is not None:
        return Path(env) if env else None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "e2e-scale" / "probes"


def resolve_precision(cfg: DictConfig) -> tuple[str, dict]:
    """(fp32 | bf16, what decided it) for ``train.precision``: an explicit value as it is with ``{}``;
    ``auto`` by the CUDA device's bf16 support or by the CPU probe, cached under ``<paths.root>/.probes/``
    and in :func:`machine_cache`, and memoised in the process."""
    requested = str(cfg.train.precision)
    if requested != "auto":
        return requested, {}
    kind = device_kind(str(cfg.train.device))
    if kind == "cuda":
        import torch

        ok = bool(torch.cuda.is_bf16_supported())
        return ("bf16" if ok else "fp32"), {
            "requested": "auto",
            "resolved": "bf16" if ok else "fp32",
            "reason": f"CUDA device {'supports' if ok else 'does not support'} bf16",
            "machine": hardware.machine_facts(None, "cuda"),
        }
    info = _cpu_probe(cfg)
    return info["resolved"], info


def resolve_memory_format(cfg: DictConfig) -> tuple[str, dict]:
    """(contiguous | channels_last, what decided it) for ``train.memory_format``: an explicit value as it
    is; ``auto`` on a CPU from the same probe as the precision (the faster layout at the precision the run
    trains in), on CUDA contiguous (not probed there). A speed choice: it does not enter any key."""
    requested = str(cfg.train.get("memory_format", "contiguous"))
    if requested != "auto":
        return requested, {}
    if device_kind(str(cfg.train.device)) == "cuda":
        return "contiguous", {"requested": "auto", "reason": "CUDA: not probed, PyTorch's default layout"}
    info = _cpu_probe(cfg)
    precision = resolve_precision(cfg)[0]
    layout = info["memory_format_by_precision"][precision]
    rates = info["variants_samples_per_s"]
    return layout, {
        "requested": "auto",
        "resolved": layout,
        "reason": ", ".join(f"{fmt} {rates[f'{precision}/{fmt}']:.1f}" for fmt in LAYOUTS)
        + f" samples/s at {precision} (channels_last needs >= {LAYOUT_MARGIN:.2f}x)",
        "cache": info["cache"],
    }


def _cpu_probe(cfg: DictConfig) -> dict:
    """The CPU probe's document for this config's step (without its key), from the cache or measured."""
    setup = probe_setup(cfg)
    key = _cache_key(setup, "cpu")
    digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    folder = Path(str(cfg.paths.root)) / PROBE_DIR
    name = f"precision-{digest}.json"
    memo = f"{folder.resolve()}/{name}"
    if memo not in _memo:
        user = machine_cache()
        paths = [folder / name] + ([user / name] if user is not None else [])
        with _locked(folder / name):
            doc = _probe_cpu(setup, key, paths)
        info = {k: v for k, v in doc.items() if k != "key"}
        info["cache"] = str(folder / name)
        _memo[memo] = info
    return dict(_memo[memo])
