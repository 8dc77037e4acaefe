"""Building the model controller: from a trained run (in-process, torch) or from a bundle (no torch).

Both go through one wiring (:func:`wire_controller`): the trained proprio features checked against
the live sensors of the run's preset, the regulator settings (the run's defaults or the bundle's,
then caution and keyword overrides, :func:`panos.runtime.regulator.regulator_config`), the payload
window, and the run's fall odometer and price of a fall where it has them.

- :func:`make_model_controller` (``sim run --controller model:RUN_DIR``, ``panos run RUN_DIR``):
  ``SpeedPredictor`` tokens, and a head that is the run's ONNX export when it can be (exported into
  the run on first use, :mod:`panos.runtime.export`: ``model.onnx``, or ``head_payload.onnx`` with
  the payload input for a run with a payload estimator), else torch; the controller's summary names
  the head that ran (``head``) and why the export was not used (``head_fallback``); the run's hazard
  (:mod:`panos.hazard.online`) gives the fall odometer.
- :func:`make_bundle_controller` (``panos run BUNDLE_DIR``): the bundle's two graphs
  (:mod:`panos.runtime.bundle`); a bundle carries no hazard model, so no fall odometer.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from panos.runtime.controller import ModelController, feature_index
from panos.runtime.protocols import Encoder, Head, PayloadWindow
from panos.runtime.regulator import Regulator, RegulatorConfig, regulator_config

if TYPE_CHECKING:
    from panos.hazard.online import FallOdometer
    from panos.model.predictor import SpeedPredictor
    from panos.runtime.onnx_head import OnnxHead

#: The ``auto`` head of a run with a payload estimator (tokens, proprio, payload_kg): the bundle's
#: head graph, cached beside ``model.onnx`` (the head alone, which has no payload input).
PAYLOAD_HEAD_FILE = "head_payload.onnx"
#: The largest |torch − onnxruntime| difference the ``auto`` head accepts.
PARITY_TOLERANCE = 1e-4


def check_features(proprio_features: Sequence[str], preset: str) -> None:
    """Refuse a model whose proprio features the live sensors of ``preset`` do not provide.

    Raises:
        SensorMismatchError: naming the missing features.
    """
    from panos.data.online import OnlineSensors

    feature_index(proprio_features, OnlineSensors(preset).feature_names, preset)


def wire_controller(
    *,
    encoder: Encoder,
    head: Head,
    proprio_features: Sequence[str],
    preset: str,
    name: str,
    caution: float | None,
    regulator_overrides: dict[str, Any],
    base: RegulatorConfig | None = None,
    async_encode: bool = False,
    payload_tracker: PayloadWindow | None = None,
    fall_odometer: FallOdometer | None = None,
    fall_cost_s: float | None = None,
    head_backend: str | None = None,
    head_fallback: str | None = None,
) -> ModelController:
    """The :class:`ModelController` of an encoder and a head on the live sensors of ``preset``."""
    from panos.data.online import OnlineSensors

    config = regulator_config(caution, base, **regulator_overrides)
    return ModelController(
        encoder=encoder,
        head=head,
        proprio_features=proprio_features,
        sensors_factory=lambda: OnlineSensors(preset),
        regulator=Regulator(config),
        async_encode=async_encode,
        name=name,
        payload_tracker=payload_tracker,
        fall_odometer=fall_odometer,
        fall_cost_s=fall_cost_s,
        head_backend=head_backend,
        head_fallback=head_fallback,
    )


def _fresh(graph: Path, weights: Path) -> bool:
    """An exported graph exists and is not older than the run's weights."""
    return graph.is_file() and not (weights.is_file() and graph.stat().st_mtime < weights.stat().st_mtime)


def _auto_onnx_head(
    run_dir: Path, onnx_path: str | Path | None, predictor: SpeedPredictor
) -> tuple[OnnxHead | None, str | None]:
    """The run's ONNX head (onnxruntime, 1 thread), exported on first use, or why there is none.

    A run without a payload estimator gets the head alone, cached as ``RUN_DIR/model.onnx`` (what
    ``panos export`` writes); a run with one gets the head with its payload input, cached as
    ``RUN_DIR/head_payload.onnx``, so that it is fed the windowed estimate and reports the estimate it
    used as ``SpeedPredictor.predict`` does. The file is (re-)exported when the run directory is
    writable and it is missing or older than the weights; the export checks parity with torch on
    random inputs (max |difference| ≤ :data:`PARITY_TOLERANCE`), so the ONNX head computes what the
    torch head does.

    Returns:
        (the head, None), or (None, the reason) when the torch head has to run instead.
    """
    from panos.runtime.onnx_head import OnnxHead

    payload = predictor.has_payload_estimator
    path = Path(onnx_path) if onnx_path else run_dir / (PAYLOAD_HEAD_FILE if payload else "model.onnx")
    weights = run_dir / "model.safetensors"
    try:
        from panos.runtime.export import export_onnx, export_payload_head, payload_frame

        if not _fresh(path, weights):
            # A per-process name: parallel evaluation workers may export the same run at once.
            mine = path.with_name(f".{path.stem}.{os.getpid()}.onnx")
            try:
                # the loaded predictor is the export's source: its weights are not read twice
                diff = export_payload_head(predictor, mine) if payload else export_onnx(run_dir, mine)
                if not diff <= PARITY_TOLERANCE:  # NaN fails too
                    return None, f"{path.name}: parity with torch {diff:.2g} > {PARITY_TOLERANCE:g}"
                os.replace(mine, path)
            finally:  # a failed export or parity check leaves nothing behind (a no-op once replaced)
                mine.unlink(missing_ok=True)
        head = OnnxHead(path, payload_frame=payload_frame(predictor.head.model) if payload else None)
        if payload and not head.takes_payload:
            # e.g. an ``onnx_path`` naming the head alone: it would estimate the payload per frame
            return None, f"{path.name}: no payload_kg input, and the run has a payload estimator"
        return head, None
    except Exception as exc:  # no onnx exporter or a read-only run: the torch head does the same work
        return None, f"{path.name}: {type(exc).__name__}: {exc}"


def make_model_controller(
    run_dir: str | Path,
    caution: float | None = None,
    *,
    head: str = "auto",
    onnx_path: str | Path | None = None,
    async_encode: bool = False,
    device: str = "cpu",
    freeze_payload_after_s: float | None = None,
    fall_cost_s: float | None = None,
    **regulator_overrides: Any,
) -> ModelController:
    """The controller behind ``sim run --controller model:RUN_DIR``.

    Args:
        run_dir: a trained run directory (``config.json`` + ``model.safetensors``).
        caution: regulator caution in [0, 1] (None: the regulator's default, 0.25).
        head: ``auto`` (the ONNX head, exported into the run on first use, falling back to torch:
            :func:`_auto_onnx_head`), ``torch`` (the run's weights through ``SpeedPredictor``) or
            ``onnx`` (an exported head run with onnxruntime, never exported here; the backbone
            still comes from the run).
        onnx_path: the ONNX file (default ``RUN_DIR/model.onnx``; for a run with a payload
            estimator ``RUN_DIR/head_payload.onnx``, under ``onnx`` only when it exists).
        async_encode: encode frames on a worker thread (robots).
        device: torch device of backbone and head.
        freeze_payload_after_s: hold the payload estimate at its value after this many seconds of
            the run (``panos.model.payload.FrozenPayloadTracker``: the ``panos-frozen`` ablation).
        fall_cost_s: a price of a fall (s) given at run time: the regulator then follows the decision
            rule on the live hazard curve at this price (``panos.hazard.online.PricedHead``), not
            the head trained at the training price. None: the head.
        **regulator_overrides: fields of :class:`RegulatorConfig` or :class:`SafetyLimits`.

    Returns:
        A controller with ``needs_camera``, ``reset(course)``, ``command(obs)``, ``summary()``.
    """
    from panos.hazard.online import FallOdometer, RunHazard, run_fall_cost
    from panos.model.predictor import SpeedPredictor

    predictor = SpeedPredictor.from_run(run_dir, device=device)
    preset = predictor.preset
    check_features(predictor.proprio_features, preset)  # before anything (the ONNX export) is written
    run_head: Head = predictor
    fallback: str | None = None
    if head == "auto":
        onnx_head, fallback = _auto_onnx_head(Path(run_dir), onnx_path, predictor)
        run_head = onnx_head or predictor
    elif head == "onnx":
        from panos.runtime.export import payload_frame
        from panos.runtime.onnx_head import OnnxHead

        path = Path(onnx_path) if onnx_path else Path(run_dir) / "model.onnx"
        frame = None
        if predictor.has_payload_estimator:
            frame = payload_frame(predictor.head.model)
            # the graph with the payload input when "auto" has written it; else the head alone, which
            # estimates the payload per frame inside (and reports no estimate)
            payload_graph = Path(run_dir) / PAYLOAD_HEAD_FILE
            if not onnx_path and _fresh(payload_graph, Path(run_dir) / "model.safetensors"):
                path = payload_graph
        run_head = OnnxHead(path, payload_frame=frame)
    elif head != "torch":
        raise ValueError(f"head must be 'auto', 'torch' or 'onnx', got {head!r}")
    backend = "torch" if run_head is predictor else "onnx"
    run_hazard = RunHazard.from_run(run_dir, fall_cost_s=fall_cost_s)
    if fall_cost_s is not None:
        if run_hazard is None:
            raise ValueError(
                "a price given at run time needs the run's hazard model (hazard.json), which this run "
                "has not (trained without hazard targets): leave --fall-cost-s out"
            )
        from panos.hazard.online import PricedHead

        run_head = PricedHead(run_hazard, fall_cost_s, head=run_head)  # type: ignore[assignment]
    tracker: PayloadWindow | None = predictor.payload_tracker()
    if tracker is not None and freeze_payload_after_s is not None:
        from panos.model.payload import FrozenPayloadTracker

        tracker = FrozenPayloadTracker(tracker, freeze_payload_after_s)
    return wire_controller(
        encoder=predictor,
        head=run_head,
        proprio_features=predictor.proprio_features,
        preset=preset,
        name=f"model:{run_dir}",
        caution=caution,
        regulator_overrides=regulator_overrides,
        async_encode=async_encode,
        payload_tracker=tracker,
        fall_odometer=None if run_hazard is None else FallOdometer(run_hazard),
        fall_cost_s=run_fall_cost(run_dir) if fall_cost_s is None else float(fall_cost_s),
        head_backend=backend,
        head_fallback=fallback,
    )


def make_bundle_controller(
    directory: str | Path,
    caution: float | None = None,
    *,
    async_encode: bool = False,
    **regulator_overrides: Any,
) -> ModelController:
    """The controller of a bundle (what ``panos run BUNDLE_DIR`` drives): onnxruntime and numpy only.

    Args:
        directory: the bundle.
        caution: regulator caution in [0, 1] (None: the bundle's).
        async_encode: encode frames on a worker thread (robots).
        **regulator_overrides: fields of :class:`RegulatorConfig` or ``SafetyLimits`` over the
            bundle's (e.g. ``control_period_s`` for the loop's rate).
    """
    from panos.runtime.bundle import Bundle

    bundle = Bundle(directory)
    check_features(bundle.proprio_features, bundle.preset)
    return wire_controller(
        encoder=bundle,
        head=bundle,
        proprio_features=bundle.proprio_features,
        preset=bundle.preset,
        name=f"bundle:{directory}",
        caution=caution,
        regulator_overrides=regulator_overrides,
        base=bundle.config.regulator,
        async_encode=async_encode,
        payload_tracker=bundle.payload_tracker(),
        fall_cost_s=bundle.config.fall_price_s,
        head_backend="onnx",
    )
