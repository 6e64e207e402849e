"""Command line: ``dlo-jax +experiment=NAME [key=value ...]`` (or ``python -m dlo_jax.main``).

The only module that imports Hydra. ``cli`` composes every job of the call first (each
job of a basic-sweeper multirun too) and validates it with ``pipeline.parse``; a bad
override, value, or a dataset or checkpoint that is missing, corrupt or of another config
ends the call with one line naming the key or file and exit status 2, before Hydra
creates a run directory. Then Hydra runs ``main``, which hands the resolved config as a
plain dict to ``dlo_jax.stages.pipeline``.
"""
from __future__ import annotations

import hashlib
import itertools
import logging
import os
import shutil
import subprocess
import sys
from importlib import resources
from pathlib import Path

import hydra
from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig, OmegaConf

from dlo_jax.config import ConfigError
from dlo_jax.data.store import DatasetError
from dlo_jax.model.checkpoint import CheckpointError
from dlo_jax.stages import pipeline, plan, preflight

CONF_MODULE = "dlo_jax.conf"
# Hydra's own flags that print or change the config source instead of running: these
# calls go to Hydra untouched
_HYDRA_FLAGS = ("--cfg", "-c", "--info", "-i", "--hydra-help", "--shell-completion", "-sc",
                "--config-path", "-cp", "--config-dir", "-cd",
                "--experimental-rerun", "--version", "--package", "-p", "--resolve")
_MULTIRUN_FLAGS = ("--multirun", "-m")
# a basic-sweeper multirun larger than this is validated on its first jobs and on one job
# per value of each swept key
MAX_VALIDATED_JOBS = 2000
log = logging.getLogger("dlo_jax")


@hydra.main(version_base=None, config_path="pkg://dlo_jax.conf", config_name="config")
def main(cfg: DictConfig):
    # Orbax and JAX log every checkpoint operation at INFO; keep the run log readable
    for name in ("absl", "jax._src.xla_bridge", "orbax", "matplotlib"):
        logging.getLogger(name).setLevel(logging.WARNING)
    raw = _anchored(OmegaConf.to_container(cfg, resolve=True), HydraConfig.get().runtime.cwd)
    _one_gpu_per_job()
    out = HydraConfig.get().runtime.output_dir
    try:
        _require_stage(raw)
        figures = pipeline.run(raw, out)  # validates everything before any work
        if figures.get("dry_run"):  # a plan logged (a Hydra flag skipped the CLI's): no run
            _remove_fresh_run_dir(out)
            return None
    except (ConfigError, DatasetError, CheckpointError) as e:
        _remove_fresh_run_dir(out)  # a run rejected before it wrote anything leaves nothing
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    # sweepers minimise the returned value
    return figures.get("val_loss")


def _anchored(raw: dict, launch: str) -> dict:
    """Relative paths (``dataset.cache_dir``, ``checkpoint``, ``train.init_from``) taken
    from the directory the command was started in, as they were validated there: with
    ``hydra.job.chdir=true`` the job runs in its run directory."""
    def anchor(v):
        if isinstance(v, str) and v and not Path(v).expanduser().is_absolute():
            return str(Path(launch) / v)
        return v

    ds, tr = raw.get("dataset") or {}, raw.get("train") or {}
    if "cache_dir" in ds:
        ds["cache_dir"] = anchor(ds["cache_dir"])
    if tr.get("init_from") not in (None, "pretrained"):
        tr["init_from"] = anchor(tr["init_from"])
    if raw.get("checkpoint") is not None:
        raw["checkpoint"] = anchor(raw["checkpoint"])
    return raw


def _require_stage(raw: dict) -> None:
    """A composed config names its stage: with ``~stage`` the pipeline's fallback would
    generate the paper dataset (hours on a CPU) instead of what was asked."""
    if "stage" not in raw:
        raise ConfigError("stage: missing (removed with ~stage?): set stage=NAME, one of "
                          f"{', '.join(pipeline.STAGES)}")


def _one_gpu_per_job() -> None:
    """``DLO_JAX_GPUS=0,1,2,3`` with a parallel multirun (hydra/launcher=local_gpus): job k
    sees only GPU k mod 4. A joblib worker keeps the GPU of its first job (JAX starts once
    per process), so with n_jobs = number of GPUs every worker holds its own."""
    gpus = os.environ.get("DLO_JAX_GPUS")
    if not gpus or "CUDA_VISIBLE_DEVICES" in os.environ:
        return
    try:
        from jax._src import xla_bridge

        if xla_bridge.backends_are_initialized():
            return
    except (ImportError, AttributeError):
        pass
    ids = [g.strip() for g in gpus.split(",") if g.strip()]
    num = HydraConfig.get().job.get("num") or 0
    os.environ["CUDA_VISIBLE_DEVICES"] = ids[int(num) % len(ids)]


def _remove_fresh_run_dir(path) -> None:
    """Hydra made ``path`` (its .hydra/ and main.log) before calling us; if that is all it
    holds, this run created it, and a run rejected before any work removes it again."""
    p = Path(path)
    if p.is_dir() and {c.name for c in p.iterdir()} <= {".hydra", "main.log"}:
        shutil.rmtree(p, ignore_errors=True)


def experiments() -> dict[str, str]:
    """``+experiment=NAME`` -> its one-line description (the YAML's first comment line)."""
    out = {}
    for f in sorted(resources.files(CONF_MODULE).joinpath("experiment").iterdir(),
                    key=lambda f: f.name):
        if not f.name.endswith(".yaml"):
            continue
        lines = [ln[1:].strip() for ln in f.read_text().splitlines()
                 if ln.startswith("#") and "@package" not in ln]
        text = lines[0] if lines else ""
        for cut in (": python -m", ":  python -m", ", with Hydra", ", with the Optuna"):
            text = text.split(cut)[0]
        out[f.name[:-5]] = text.rstrip(":,. ")
    return out


STAGE_HELP = {
    "generate": "simulate a dataset of cable trajectories (C MuJoCo, MJX or the jax step)",
    "train": "train the dynamics model on its dataset (generated if missing), then evaluate it",
    "eval_model": "open-loop rollout errors of a trained model on held-out trajectories",
    "control": "closed-loop MPPI trials (U-shape or random goals) with a trained or shipped model",
}


def usage() -> str:
    exps = experiments()
    width = max(map(len, exps)) + 2
    lines = ["usage: dlo-jax +experiment=NAME [key=value ...] [--multirun]",
             "       (python -m dlo_jax.main is the same command)", "",
             "stages (stage=NAME; each experiment sets one):"]
    assert set(STAGE_HELP) == set(pipeline.STAGES)
    lines += [f"  {k:<{width}}{v}" for k, v in STAGE_HELP.items()]
    lines += ["", "experiments (+experiment=NAME):"]
    lines += [f"  {k:<{width}}{v}" for k, v in exps.items()]
    lines += ["", "config groups: sim, sim/cable, dataset, model, train, controller, eval",
              "  e.g. dlo-jax +experiment=train dataset=small sim.backend=mujoco",
              "configuration reference: docs/configuration.md; Hydra's own help: --hydra-help"]
    return "\n".join(lines)


def _one_line(e: BaseException) -> str:
    """Hydra's multi-line messages -> one line: the message lines, a list of options after
    a line ending in ':' joined by commas, without the indented full_key/object detail."""
    parts, options = [], []
    for ln in str(e).splitlines():
        if not ln.strip():
            continue
        if ln.startswith((" ", "\t")):
            if parts and parts[-1].endswith(":") and not ln.strip().startswith("full_key"):
                options.append(ln.strip())
                continue
            break
        if options:
            break
        parts.append(ln.strip())
    if options:
        parts[-1] += " " + ", ".join(options)
    return " ".join(parts) or type(e).__name__


def _parse(overrides: list[str]) -> list:
    try:
        return OverridesParser.create().parse_overrides(overrides)
    except Exception as e:  # noqa: BLE001 - Hydra's parse errors have several types
        raise ConfigError(f"override: {_one_line(e)}") from None


def _compose(overrides: list[str], name: str = "config", **kw) -> DictConfig:
    try:
        return compose(config_name=name, overrides=overrides, **kw)
    except Exception as e:  # noqa: BLE001 - composition errors have many types
        raise ConfigError(f"override: {_one_line(e)}") from None


def _is_group(override) -> bool:
    """``dataset=small``, ``sim/cable=lab_wire``, ``+experiment=x``: a config group choice."""
    key = override.get_key_element().lstrip("+~")
    return "." not in key and resources.files(CONF_MODULE).joinpath(key).is_dir()


def _jobs(overrides: list[str], multirun: bool, name: str = "config") -> list[list[str]]:
    """The override lists of the call's jobs: one, or a basic sweeper's product (its
    ``hydra.sweeper.params`` included). Raises ConfigError on a malformed override."""
    parsed = _parse(overrides)
    if not multirun:
        return [overrides]
    base = [o.input_line for o in parsed if not o.is_sweep_override()]
    axes = [_sweep_values(o) for o in parsed if o.is_sweep_override()]
    hcfg = _compose(base, name, return_hydra_config=True)
    if "basic" not in str(OmegaConf.select(hcfg, "hydra.sweeper._target_", default="basic")).lower():
        return [base]  # Optuna & co. draw their jobs later: validate the fixed part
    keys = {o.get_key_element() for o in parsed}
    for k, v in (OmegaConf.select(hcfg, "hydra.sweeper.params", default=None) or {}).items():
        if k not in keys:  # the sweeper's own grammar: a,b / range(...) / choice(...) / glob(...)
            axes.append(_sweep_values(_parse([f"{k}={v}"])[0]))
    if not all(axes):
        raise ConfigError("--multirun: a swept key has no values (e.g. range(1,1)): the grid "
                          "has no jobs")
    jobs = [list(c) for c in itertools.islice(itertools.product(*axes), MAX_VALIDATED_JOBS)]
    # past the first MAX_VALIDATED_JOBS, still every value of every axis once (the others
    # at their first): a bad value late in a long grid is found before the first job
    seen = {(i, v) for c in jobs for i, v in enumerate(c)}
    for i, axis in enumerate(axes):
        jobs += [[v if j == i else a[0] for j, a in enumerate(axes)]
                 for v in axis if (i, v) not in seen]
    return [base + c for c in jobs]


def _sweep_values(override) -> list[str]:
    key = override.get_key_element()
    if not override.is_sweep_override():
        return [f"{key}={override.get_value_element_as_str()}"]
    return [f"{key}={v}" for v in override.sweep_string_iterator()]


def _parallel_launcher(args: list[str]) -> bool:
    """A multirun whose jobs run in other processes (joblib, submitit): validating them
    must not start JAX's GPU backend here, which would hold most of a GPU they need."""
    return any(a.startswith(("hydra/launcher=", "+hydra/launcher=")) and not a.endswith("=basic")
               for a in args)


def _job_config(job: list[str], cache: dict, name: str = "config") -> dict:
    """The resolved config of one job. Jobs differing only in plain values share one
    composition (the values are set on a copy, as Hydra sets them after composing), so a
    270-job grid costs one compose per group choice, not 270."""
    parsed = _parse(job)
    groups = tuple(o.input_line for o in parsed
                   if _is_group(o) or o.key_or_group.split(".")[0] == "hydra")
    if groups not in cache:
        cache[groups] = _compose(list(groups), name)
    cfg = cache[groups].copy()
    try:
        for o in parsed:
            if o.input_line in groups:
                continue
            if o.is_delete():
                raise ValueError("deletion")  # rare: let Hydra compose it
            OmegaConf.update(cfg, o.key_or_group, o.value(), merge=True,
                             force_add=o.is_force_add() or o.is_add())
        return OmegaConf.to_container(cfg, resolve=True)
    except Exception:  # noqa: BLE001 - Hydra's own composition gives the message users know
        cfg = _compose(job, name)
    try:
        return OmegaConf.to_container(cfg, resolve=True)
    except Exception as e:  # noqa: BLE001 - interpolation errors have several types
        raise ConfigError(f"override: {_one_line(e)}") from None


def _check_xla_flags() -> None:
    """An unknown flag in ``XLA_FLAGS`` aborts the process when JAX starts its backend (a
    fatal log, no exception): a child process tries the flags first, once per value (an
    accepted value is remembered under the user's cache)."""
    flags = os.environ.get("XLA_FLAGS", "").strip()
    if not flags:
        return
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "dlo_jax" / "xla_flags"
    mark = cache / hashlib.sha256(flags.encode()).hexdigest()[:16]
    if mark.is_file():
        return
    try:
        r = subprocess.run([sys.executable, "-c", "import jax; jax.devices()"],
                           capture_output=True, text=True, timeout=300)
    except subprocess.TimeoutExpired:
        return  # a slow backend start is not the flags' fault: JAX will say more itself
    if r.returncode != 0:
        lines = [ln for ln in r.stderr.splitlines() if "XLA_FLAGS" in ln] or r.stderr.splitlines()[-1:]
        why = lines[-1].split("] ", 1)[-1] if lines else f"exit status {r.returncode}"
        if "XLA_FLAGS" not in why:
            return  # JAX fails to start for another reason: it says so itself, in the run
        raise ConfigError(f"XLA_FLAGS: {why} (JAX aborts on it; the flags: {flags!r})")
    try:
        cache.mkdir(parents=True, exist_ok=True)
        mark.write_text(flags + "\n")
    except OSError:
        pass  # not remembered: the next call tries again


def _check_hydra(overrides: list[str], multirun: bool, name: str = "config") -> None:
    """Hydra's own settings that would otherwise fail inside Hydra: the run (sweep)
    directory and the log levels of ``hydra.job_logging``."""
    hcfg = _compose(overrides, name, return_hydra_config=True)
    key = "hydra.sweep.dir" if multirun else "hydra.run.dir"
    try:
        d = OmegaConf.select(hcfg, key)
    except Exception:  # noqa: BLE001 - an interpolation only Hydra's run can resolve
        d = None
    if d is not None:  # Hydra makes it before any check of ours could run in it
        if not isinstance(d, str) or not d:
            raise ConfigError(f"{key}={d!r}: expected a directory path")
        preflight.check_dir(key, d, Path(d).expanduser())
    logging_cfg = OmegaConf.to_container(OmegaConf.select(hcfg, "hydra.job_logging") or {},
                                         resolve=False)
    levels = logging.getLevelNamesMapping()
    nodes = {"root": logging_cfg.get("root")} | {
        f"{group}.{n}": v for group in ("loggers", "handlers")
        for n, v in (logging_cfg.get(group) or {}).items()}
    for where, node in nodes.items():
        level = node.get("level") if isinstance(node, dict) else None
        if level is not None and not (isinstance(level, int) or str(level).upper() in levels):
            raise ConfigError(f"hydra.job_logging.{where}.level={level!r}: allowed: "
                              f"{', '.join(sorted(levels, key=levels.get))}")


def _config_name(args: list[str]) -> tuple[str | None, list[str]]:
    """-> (the root config's name, None where not given; the arguments without
    -cn/--config-name)."""
    name, rest, i = None, [], 0
    while i < len(args):
        a = args[i]
        key, eq, value = a.partition("=")
        if key in ("-cn", "--config-name"):
            if not eq:
                if i + 1 >= len(args):
                    raise ConfigError(f"{a}: needs a config name")
                value, i = args[i + 1], i + 1
            name = value
        else:
            rest.append(a)
        i += 1
    return name, rest


def validate(args: list[str], plans: list | None = None) -> int:
    """Composes and validates every job of the call (``-cn NAME`` picks the root config
    of ``dlo_jax/conf/``, as Hydra does); the number of jobs checked. ``plans``: a list
    that receives each ``dry_run=true`` job's plan (``stages.plan.describe``)."""
    name, args = _config_name(args)
    name = name or "config"
    multirun = any(a in _MULTIRUN_FLAGS for a in args)
    overrides = [a for a in args if a not in _MULTIRUN_FLAGS]
    # the jobs of a parallel launcher see this machine's GPUs if it has any (a Slurm
    # launcher's nodes may differ: there the nodes' own checks still run, before any work)
    gpu = shutil.which("nvidia-smi") is not None if multirun and _parallel_launcher(overrides) else None
    GlobalHydra.instance().clear()
    cache: dict = {}
    try:
        with initialize_config_module(config_module=CONF_MODULE, version_base=None):
            jobs = _jobs(overrides, multirun, name)
            _check_hydra(jobs[0] if multirun else overrides, multirun, name)
            for job in jobs:
                try:
                    raw = _job_config(job, cache, name)
                    _require_stage(raw)
                    cfg = pipeline.parse(raw, gpu=gpu)
                    if cfg["dry_run"] and plans is not None:
                        plans.append((job, plan.describe(cfg)))
                except ConfigError as e:
                    if multirun:
                        raise ConfigError(f"{e} (job: {' '.join(job)})") from None
                    raise
    finally:
        GlobalHydra.instance().clear()
    return len(jobs)


def cli(argv: list[str] | None = None) -> None:
    """Entry point of ``dlo-jax`` and ``python -m dlo_jax.main``."""
    args = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in args):
        print(usage())
        sys.exit(0)
    if not any(a.split("=")[0] in _HYDRA_FLAGS for a in args):
        try:
            _check_xla_flags()  # before anything here starts JAX's backend
            plans: list = []
            n = validate(args, plans)
        except (ConfigError, DatasetError, CheckpointError) as e:
            print(f"error: {e}", file=sys.stderr)
            sys.exit(2)
        if plans and len(plans) < n:  # a sweep over dry_run: neither half would be what was meant
            print("error: dry_run: swept over true and false; give one value", file=sys.stderr)
            sys.exit(2)
        if plans:  # dry_run=true: the plan of every job, and no run directory
            for job, lines in plans:
                if n > 1:
                    print(f"job: {' '.join(job)}")
                print("\n".join(lines))
            sys.exit(0)
    # Hydra's parser takes its flags only before the overrides (argparse stops at the
    # first flag after positionals): where the user put -m or -cn does not matter here
    flags = [a for a in args if a in _MULTIRUN_FLAGS]
    if any(a.partition("=")[0] in _HYDRA_FLAGS for a in args):
        sys.argv = [sys.argv[0], *args]  # Hydra's own flags: its parser, as given
    else:
        name, rest = _config_name([a for a in args if a not in _MULTIRUN_FLAGS])
        named = ["--config-name", name] if name is not None else []
        sys.argv = [sys.argv[0], *flags, *named, *rest]
    main()


if __name__ == "__main__":
    cli()
