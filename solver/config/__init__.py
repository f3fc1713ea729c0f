"""A run's configuration: typed sections, presets as data, one schema for every client.

`make_config(method, preset, overrides)` builds a `SolverConfig`: defaults <
preset (solver.config.presets) < the method's defaults (solver.methods) <
overrides. A parameter is named by its path, "section.field" (or "seed",
"device" at the top); overrides may also nest ({"model": {"code_size": 32}}).
`parameter_schema()` is the one list of parameters that the API, the CLI and
the web form show. Pure Python (pydantic), no torch and no numpy.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from solver.config import legacy
from solver.config.presets import PRESETS
from solver.config.sections import (
    MAX_LIST_LENGTH,
    NRICP_STRATEGIES,
    CcSection,
    InputSection,
    Int,
    LossesSection,
    ModelSection,
    NricpSection,
    OutputsSection,
    ProgressiveSection,
    QualitySection,
    RefineSection,
    SamplingSection,
    ScheduleSection,
    StartSection,
    TrackingSection,
    knob,
)
from solver.methods import METHODS as _REGISTRY
from solver.methods import has_surface

METHODS = tuple(_REGISTRY)
SURFACE_METHODS = tuple(n for n, m in _REGISTRY.items() if m.surface)
__all__ = ["MAX_LIST_LENGTH", "METHODS", "NRICP_STRATEGIES", "PRESETS", "SURFACE_METHODS",
           "SolverConfig",
           "decoder_parameters", "effective_iterations", "effective_window_end", "has_surface",
           "make_config", "parameter_schema", "total_steps"]

MAX_DECODER_PARAMETERS = 64_000_000  # the atlas decoder's weights, all patches
MAX_GRID_VERTICES = 262_144  # n_patches x mesh_resolution^2: one frame's surface grid
MAX_LOG_ROWS = 20_000  # iterations / log_every: loss rows a job keeps and answers


class SolverConfig(BaseModel):
    """Every setting of one reconstruction run, by component."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    method: Literal[tuple(_REGISTRY)] = "our"  # type: ignore[valid-type]
    preset: Literal[tuple(PRESETS)] = "fast"  # type: ignore[valid-type]
    seed: Int = knob(0, "random seed; runs are reproducible for a seed", public=True, ge=0,
                     le=2**32 - 1)
    device: Literal["auto", "cpu", "cuda"] = knob("auto", "cpu, cuda or auto", public=True)
    model: ModelSection = Field(default_factory=ModelSection)
    start: StartSection = Field(default_factory=StartSection)
    schedule: ScheduleSection = Field(default_factory=ScheduleSection)
    sampling: SamplingSection = Field(default_factory=SamplingSection)
    progressive: ProgressiveSection = Field(default_factory=ProgressiveSection)
    losses: LossesSection = Field(default_factory=LossesSection)
    refine: RefineSection = Field(default_factory=RefineSection)
    quality: QualitySection = Field(default_factory=QualitySection)
    tracking: TrackingSection = Field(default_factory=TrackingSection)
    nricp: NricpSection = Field(default_factory=NricpSection)
    cc: CcSection = Field(default_factory=CcSection)
    input: InputSection = Field(default_factory=InputSection)
    outputs: OutputsSection = Field(default_factory=OutputsSection)

    @model_validator(mode="after")
    def _consistent(self) -> SolverConfig:
        """Checks that span fields; ValueError naming the parameter's path."""
        m, s, o = self.model, self.sampling, self.outputs

        def need(ok: bool, path: str, what: str) -> None:
            if not ok:
                raise ValueError(f"parameter {path!r} must be {what}, got {self.get(path)!r}")

        weights = decoder_parameters(self)
        need(weights <= MAX_DECODER_PARAMETERS, "model.decoder_widths",
             f"small enough for at most {MAX_DECODER_PARAMETERS:,} decoder weights over all "
             f"patches (these give {weights:,})")
        need(s.atlas_points >= m.n_patches, "sampling.atlas_points", "at least model.n_patches")
        need(s.metric_points == 0 or m.n_patches <= s.metric_points <= s.atlas_points,
             "sampling.metric_points", "0 (all) or between model.n_patches and atlas_points")
        need(s.late_atlas_points == 0 or max(m.n_patches, s.metric_points) <= s.late_atlas_points,
             "sampling.late_atlas_points",
             "0 (off) or at least model.n_patches (and metric_points)")
        need(self.progressive.start <= self.progressive.end, "progressive.start",
             "at most progressive.end")
        need(self.quality.strain_check <= self.quality.strain_poor, "quality.strain_poor",
             "at least quality.strain_check")
        need(o.eval_points >= m.n_patches, "outputs.eval_points", "at least model.n_patches")
        need(m.n_patches * o.mesh_resolution**2 <= MAX_GRID_VERTICES, "outputs.mesh_resolution",
             f"at most {math.isqrt(MAX_GRID_VERTICES // m.n_patches)} with {m.n_patches} "
             f"patches (n_patches x mesh_resolution^2 <= {MAX_GRID_VERTICES:,})")
        fewest = -(-self.schedule.iterations // MAX_LOG_ROWS)
        need(self.schedule.iterations // o.log_every <= MAX_LOG_ROWS, "outputs.log_every",
             f"between {fewest} (iterations / {MAX_LOG_ROWS:,}: at most {MAX_LOG_ROWS:,} loss "
             f"rows) and 1,000,000")
        return self

    def get(self, path: str) -> Any:
        """The value at "section.field" (or a top-level name)."""
        node: Any = self
        for part in path.split("."):
            node = getattr(node, part)
        return node

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready nested dictionary (tuples become lists)."""
        return self.model_dump(mode="json")

    def replace(self, changes: Mapping[str, Any]) -> SolverConfig:
        """A copy with path -> value changes applied and checked."""
        data = self.to_dict()
        for path, value in changes.items():
            _set(data, path, value)
        return _validated(data)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SolverConfig:
        """Inverse of `to_dict`; also reads the flat layout stored before sections."""
        data = _flatten(legacy.nest(data) if legacy.is_flat(data) else data)
        if any(path.startswith("refine.") for path in data) and "refine.alpha_arap" not in data:
            # stored before the refinement had its rigidity term: run what was resolved
            data["refine.alpha_arap"] = 0.0
        method, preset = data.pop("method", "our"), data.pop("preset", "fast")
        return make_config(method, preset, data)


def _unknown(path: str) -> ValueError:
    """The error for an unknown path, with the path meant where it can tell
    (the flat name of earlier versions, or the field's own name)."""
    leaf = path.rsplit(".", 1)[-1]
    known = [p for p in parameter_paths() if p.rsplit(".", 1)[-1] == leaf]
    meant = legacy.FLAT_TO_PATH.get(path) or (known[0] if len(known) == 1 else None)
    hint = f"; did you mean {meant!r}?" if meant and meant != path else ""
    return ValueError(f"unknown parameter {path!r}{hint}")


def _set(data: dict[str, Any], path: str, value: Any) -> None:
    *sections, name = path.split(".")
    node = data
    for part in sections:
        child = node.get(part)
        if not isinstance(child, dict):
            raise _unknown(path)
        node = child
    if name not in node or isinstance(node[name], dict):
        raise _unknown(path)
    node[name] = value


def parameter_paths() -> list[str]:
    """Every parameter's path ("section.field"; "seed" and "device" at the top)."""
    return [p for p in _flatten(SolverConfig().to_dict()) if p not in ("method", "preset")]


def _flatten(overrides: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"model": {"code_size": 32}, "outputs.log_every": 5} -> path -> value."""
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_flatten(value, path + "."))
        else:
            out[path] = value
    return out


def _validated(data: dict[str, Any]) -> SolverConfig:
    """SolverConfig from a nested dict; ValueError naming the first bad parameter."""
    try:
        return SolverConfig.model_validate(data)
    except ValidationError as exc:
        error = exc.errors()[0]
        path = ".".join(str(p) for p in error["loc"] if not isinstance(p, int))
        message = str(error["msg"]).removeprefix("Value error, ")
        if message.startswith("parameter "):
            raise ValueError(message) from None
        if error["type"] == "extra_forbidden":
            raise ValueError(f"unknown parameter {path!r}") from None
        raise ValueError(f"parameter {path!r}: {message} (got {error.get('input')!r})") from None


def make_config(method: str = "our", preset: str = "fast",
                overrides: Mapping[str, Any] | None = None) -> SolverConfig:
    """The configuration of `method` under `preset`, with overrides (path -> value,
    or nested sections) applied; None values are ignored.

    An explicit `schedule.iterations` is taken as it is (the preset's per-frame
    floor is then off). Raises ValueError for an unknown method, preset or
    parameter, or a bad value, naming it.
    """
    if method not in _REGISTRY:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    given = {k: v for k, v in _flatten(overrides or {}).items() if v is not None}
    for forbidden in ("method", "preset"):
        if forbidden in given:
            raise ValueError(f"parameter {forbidden!r}: pass it as its own argument")
    data = SolverConfig(method=method, preset=preset).to_dict()
    chosen = {path: value for path, (value, _) in PRESETS[preset].items()}
    chosen.update({path: value for path, (value, _) in _REGISTRY[method].defaults.items()})
    if preset == "paper" and "model.code_size" not in given:
        widths = chosen.get("model.encoder_widths", data["model"]["encoder_widths"])
        code = chosen.get("model.code_size", data["model"]["code_size"])
        chosen["model.encoder_widths"] = (*widths[:-1], code)
    if "schedule.iterations" in given and "schedule.iterations_per_frame" not in given:
        chosen["schedule.iterations_per_frame"] = 0
    for path, value in {**chosen, **given}.items():
        _set(data, path, list(value) if isinstance(value, tuple) else value)
    return _validated(data)


def decoder_parameters(config: SolverConfig) -> int:
    """Weights of the atlas decoder, all patches: (2 + code) -> widths -> 3 each."""
    sizes = [2 + config.model.code_size, *config.model.decoder_widths, 3]
    return config.model.n_patches * sum((a + 1) * b for a, b in itertools.pairwise(sizes))


def effective_iterations(config: SolverConfig, n_frames: int) -> int:
    """The steps a run on n_frames frames takes: max(iterations,
    iterations_per_frame x n_frames), capped at 10,000,000."""
    s = config.schedule
    return min(max(s.iterations, s.iterations_per_frame * n_frames), 10_000_000)


def with_effective_iterations(config: SolverConfig, n_frames: int
                              ) -> tuple[SolverConfig, str | None]:
    """config with schedule.iterations set to `effective_iterations`, and a note
    for the run's report where that changed the step count (else None)."""
    steps = effective_iterations(config, n_frames)
    if steps == config.schedule.iterations:
        return config, None
    note = (f"{steps} iterations instead of {config.schedule.iterations}: at least "
            f"{config.schedule.iterations_per_frame} per frame for {n_frames} frames")
    return config.replace({"schedule.iterations": steps}), note


def total_steps(config: SolverConfig, n_frames: int) -> int:
    """All the steps a run on n_frames frames reports (`Progress.total`): the
    training's `effective_iterations`, then the refinement's for atlas methods."""
    refine = config.refine.steps if has_surface(config.method) else 0
    return effective_iterations(config, n_frames) + refine


def effective_window_end(config: SolverConfig, n_frames: int) -> float:
    """Where (fraction of the steps) the progressive window covers n_frames
    frames: progressive.end, or with frame_steps k > 0, start + (n_frames -
    initial frames) x k / steps, capped at end. Rounded to 6 decimals, so that
    applying it twice changes nothing."""
    p = config.progressive
    if not p.enabled or p.frame_steps == 0:
        return p.end
    missing = max(n_frames - p.initial_frames, 0)
    end = p.start + missing * p.frame_steps / effective_iterations(config, n_frames)
    return min(p.end, round(end, 6))


def _kind(default: Any) -> str:
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, tuple):
        return "list[int]" if default and isinstance(default[0], int) else "list[float]"
    return type(default).__name__


def _fields(model: type[BaseModel], defaults: BaseModel, prefix: str) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for name, info in model.model_fields.items():
        value = getattr(defaults, name)
        if isinstance(value, BaseModel):
            out.update(_fields(type(value), value, f"{prefix}{name}."))
            continue
        if name in ("method", "preset"):
            continue
        spec: dict[str, Any] = {
            "type": _kind(value),
            "default": list(value) if isinstance(value, tuple) else value,
            "description": info.description or "",
            "public": bool((info.json_schema_extra or {}).get("public")),
            "section": prefix.rstrip(".") or None,
        }
        choices = getattr(info.annotation, "__args__", None)
        if choices and all(isinstance(c, str) for c in choices):
            spec["choices"] = list(choices)
        for meta in info.metadata:
            for bound, key in (("ge", "minimum"), ("gt", "exclusive_minimum"),
                               ("le", "maximum"), ("lt", "exclusive_maximum")):
                if getattr(meta, bound, None) is not None:
                    spec[key] = getattr(meta, bound)
        out[f"{prefix}{name}"] = spec
    return out


def parameter_schema(method: str = "our", preset: str = "fast") -> dict[str, dict[str, Any]]:
    """Every parameter: path -> {type, default (of method under preset), description,
    public, section, and where they apply choices, minimum, maximum, ...}."""
    return _fields(SolverConfig, make_config(method, preset), "")
