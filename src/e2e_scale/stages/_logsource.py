"""Which log folder the study reads, decided in one place.

The log comes from one origin: this config's ``generate`` artifact (no ``source=``), the ``import`` of a
dataset (``source=`` with ``format=`` other than native), or ``source=`` itself (a native log folder, read
as it is). With ``convert_frames.to`` set, the study reads the ``convert-frames`` artifact of that origin
instead. convert-frames and validate declare their inputs with :func:`comes_from` and
:func:`converts_frames`, and read the folders with :func:`origin_folder` and :func:`log_folder`, so the
inputs that enter their keys and the folders they read cannot disagree.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from omegaconf import DictConfig

from e2e_scale import importers
from e2e_scale.errors import UserError
from e2e_scale.logs import schema
from e2e_scale.stages import registry

#: the stages a log folder can come from (None: ``source=`` itself)
ORIGINS = ("generate", "import")


def origin(cfg: DictConfig) -> str | None:
    """The stage whose artifact is the log (``generate``, ``import``), or None for ``source=`` itself."""
    if not cfg.source:
        return "generate"
    return "import" if importers.imports(cfg) else None


def comes_from(stage: str) -> Callable[[DictConfig], bool]:
    """``Input(stage, when=comes_from(stage))``: the input applies where the log comes from ``stage``."""
    if stage not in ORIGINS:
        raise ValueError(f"{stage}: a log comes from one of {ORIGINS}")
    return lambda cfg: origin(cfg) == stage


def converts_frames(cfg: DictConfig) -> bool:
    """Whether the study reads its log folder with the frames converted (``convert_frames.to``)."""
    return bool(cfg.convert_frames.to)


def origin_folder(cfg: DictConfig, overrides: Sequence[str] = ()) -> Path:
    """The log folder of the origin (before any frame conversion); one line when it is not a log folder."""
    stage = origin(cfg)
    if stage is not None:
        folder = registry.read(stage, cfg, overrides).log_folder
    else:
        folder = Path(cfg.source).resolve()  # as the identities key it
        if not folder.is_dir():
            raise UserError(f"source={folder} is not a directory; point it at a log folder")
    if not (folder / schema.SESSIONS_FILE).is_file():
        raise UserError(
            f"{folder / schema.SESSIONS_FILE} not found: {folder} is not a log folder; point source= at a "
            "folder in the format of docs/data-format.md (or run e2e-scale generate)"
        )
    return folder


def log_folder(cfg: DictConfig, overrides: Sequence[str] = ()) -> Path:
    """The folder the study reads (validate checks it): the converted one, else the origin's."""
    if converts_frames(cfg):
        return registry.read("convert-frames", cfg, overrides).log_folder
    return origin_folder(cfg, overrides)
