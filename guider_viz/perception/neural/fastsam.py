"""FastSAM instance segmentation (Zhao et al., 2023) from an ultralytics ONNX export, run by onnxruntime.

FastSAM is a YOLOv8-seg network: ``images`` [1, 3, H, W] in, ``output0`` [1, 4 + nc + nm, A]
(box cx, cy, w, h in input pixels, nc class scores, nm = 32 mask coefficients per anchor) and
``output1`` [1, nm, H/4, W/4] (mask prototypes) out. Decoding follows ultralytics: letterbox,
confidence threshold, NMS, masks = sigmoid(coefficients @ prototypes) upsampled, letterbox undone,
cropped to the box and thresholded, at the size of the original image.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from guider_viz.errors import ConfigError
from guider_viz.perception.backends import BackendConfig, BackendUnavailable, ImageEvidence, InstanceMasks

INSTALL_HINT = "pip install 'guider-viz[neural]'"
EXPORT_HINT = (
    "download FastSAM-s.pt or FastSAM-x.pt (https://github.com/CASIA-IVA-Lab/FastSAM), export it with "
    "`yolo export model=FastSAM-s.pt format=onnx` (ultralytics) and set [perception.segmentation] "
    'backend = "fastsam", weights = "/path/to/FastSAM-s.onnx"'
)
OUTPUTS = ("output0", "output1")  # the names ultralytics gives the detections and the prototypes


@dataclass(frozen=True)
class FastSAMParams:
    """Thresholds and limits of FastSAM decoding (defaults: FastSAM's own predictor settings)."""

    confidence: float = 0.4  # a box is kept when its best class score exceeds this (FastSAM conf)
    iou: float = 0.9  # NMS drops a box whose IoU with a kept, higher-scoring box exceeds this (FastSAM iou)
    max_masks: int = 100  # at most this many masks, highest scores first
    mask_threshold: float = 0.5  # a pixel is in a mask where sigmoid(coefficients @ prototypes) exceeds this
    pad_value: int = 114  # grey of the letterbox border (ultralytics LetterBox)
    input_size: int = 640  # letterbox side for exports with a dynamic input size (fixed exports use theirs)

    def __post_init__(self) -> None:
        if not 0.0 <= self.confidence < 1.0:
            raise ConfigError(f"fastsam confidence must be in [0, 1), got {self.confidence}")
        if not 0.0 < self.iou <= 1.0:
            raise ConfigError(f"fastsam iou must be in (0, 1], got {self.iou}")
        if self.max_masks < 1:
            raise ConfigError(f"fastsam max_masks must be at least 1, got {self.max_masks}")
        if not 0.0 < self.mask_threshold < 1.0:
            raise ConfigError(f"fastsam mask_threshold must be in (0, 1), got {self.mask_threshold}")
        if self.input_size < 32 or self.input_size % 32:
            raise ConfigError(f"fastsam input_size must be a positive multiple of 32, got {self.input_size}")


@dataclass(frozen=True)
class Letterbox:
    """How an image was fitted into the network input: input = original * scale + (pad_x, pad_y)."""

    scale: float  # input pixels per original pixel
    pad_x: int  # columns of border left of the image
    pad_y: int  # rows of border above the image
    resized: tuple[int, int]  # (height, width) of the scaled image inside the input


def letterbox(rgb: np.ndarray, size: tuple[int, int], pad_value: int = 114) -> tuple[np.ndarray, Letterbox]:
    """The 1x3xHxW float32 input (RGB / 255) of an image scaled into ``size`` (H, W) keeping its aspect ratio."""
    h, w = rgb.shape[:2]
    scale = min(size[0] / h, size[1] / w)
    new_h, new_w = round(h * scale), round(w * scale)
    dh, dw = (size[0] - new_h) / 2, (size[1] - new_w) / 2
    top, left = round(dh - 0.1), round(dw - 0.1)
    resized = rgb if (new_h, new_w) == (h, w) else cv2.resize(rgb, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    canvas = np.full((size[0], size[1], 3), pad_value, np.uint8)
    canvas[top : top + new_h, left : left + new_w] = resized
    blob = canvas.transpose(2, 0, 1)[None].astype(np.float32) / 255.0
    return blob, Letterbox(scale, left, top, (new_h, new_w))


def nms(boxes: np.ndarray, scores: np.ndarray, iou: float, max_keep: int) -> np.ndarray:
    """Indices of the boxes (Nx4 x1, y1, x2, y2) greedy NMS keeps, highest score first."""
    order = np.argsort(-scores, kind="stable")
    areas = np.prod(np.clip(boxes[:, 2:] - boxes[:, :2], 0, None), axis=1)
    keep: list[int] = []
    while order.size and len(keep) < max_keep:
        best, rest = order[0], order[1:]
        keep.append(int(best))
        lo = np.maximum(boxes[best, :2], boxes[rest, :2])
        hi = np.minimum(boxes[best, 2:], boxes[rest, 2:])
        inter = np.prod(np.clip(hi - lo, 0, None), axis=1)
        overlap = inter / np.maximum(areas[best] + areas[rest] - inter, 1e-9)
        order = rest[overlap <= iou]
    return np.asarray(keep, dtype=np.intp)


def _differs(found: list[Any], expected: list[int | None]) -> bool:
    """Whether a shape has another rank or another value where both are known (symbolic dims pass)."""
    return len(found) != len(expected) or any(
        isinstance(d, int) and e is not None and d != e for d, e in zip(found, expected)
    )


def check_outputs(shape0: list[Any], shape1: list[Any], input_hw: tuple[int, int], path: Path | None) -> None:
    """BackendUnavailable naming the output whose shape is not that of a YOLOv8-seg export."""
    expected1 = [1, None, input_hw[0] // 4, input_hw[1] // 4]
    if _differs(shape1, expected1):
        raise BackendUnavailable(
            f"{path}: output 'output1' has shape {shape1}, but a FastSAM (YOLOv8-seg) export "
            f"has mask prototypes [1, 32, {expected1[2]}, {expected1[3]}]; {EXPORT_HINT}"
        )
    nm = shape1[1]
    rows = shape0[1] if len(shape0) == 3 else None
    too_few = isinstance(rows, int) and isinstance(nm, int) and rows < 4 + 1 + nm
    if _differs(shape0, [1, None, None]) or too_few:
        raise BackendUnavailable(
            f"{path}: output 'output0' has shape {shape0}, but a FastSAM (YOLOv8-seg) export "
            f"has detections [1, 4 + classes + {nm}, anchors]; {EXPORT_HINT}"
        )


def _input_signature(session: Any, params: FastSAMParams, path: Path | None) -> tuple[str, tuple[int, int]]:
    """The input's name and (H, W), after checking the graph has the inputs and outputs of an export."""
    inputs = session.get_inputs()
    shape = inputs[0].shape if len(inputs) == 1 else []
    if len(shape) != 4 or shape[1] != 3:
        found = [(i.name, i.shape) for i in inputs]
        raise BackendUnavailable(
            f"{path}: inputs {found}, but a FastSAM export has one input 'images' [1, 3, H, W]; {EXPORT_HINT}"
        )
    h, w = (d if isinstance(d, int) else params.input_size for d in shape[2:])
    hw = (h, w)
    outputs = {o.name: o.shape for o in session.get_outputs()}
    for name in OUTPUTS:
        if name not in outputs:
            raise BackendUnavailable(
                f"{path}: no output {name!r} (outputs: {', '.join(outputs)}); a FastSAM export "
                f"has 'output0' (detections) and 'output1' (mask prototypes); {EXPORT_HINT}"
            )
    check_outputs(list(outputs["output0"]), list(outputs["output1"]), hw, path)
    return inputs[0].name, hw


def _providers(ort: Any, device: str) -> list[Any]:
    """onnxruntime execution providers for the configured device ("cpu", "cuda", "cuda:N")."""
    if device == "cpu":
        return ["CPUExecutionProvider"]
    kind, _, index = device.partition(":")
    if kind != "cuda" or not (index == "" or index.isdigit()):
        raise BackendUnavailable(f'device {device!r} of the fastsam backend is not supported; use "cpu" or "cuda"')
    if "CUDAExecutionProvider" not in ort.get_available_providers():
        raise BackendUnavailable(
            f"the fastsam backend was asked for device {device!r} but onnxruntime "
            f"{ort.__version__} has no CUDAExecutionProvider; pip install onnxruntime-gpu "
            'or set [perception.segmentation] device = "cpu"'
        )
    return [("CUDAExecutionProvider", {"device_id": int(index or 0)}), "CPUExecutionProvider"]


def open_session(path: Path | None, device: str = "cpu") -> Any:
    """An onnxruntime session of the FastSAM export at ``path``, or BackendUnavailable saying what is missing."""
    try:
        import onnxruntime as ort
    except ImportError as exc:
        raise BackendUnavailable(f"the fastsam backend needs onnxruntime: {INSTALL_HINT} ({exc})") from None
    if path is None:
        raise BackendUnavailable(f"the fastsam backend needs an ONNX export of FastSAM: {EXPORT_HINT}")
    path = Path(path)
    if not path.is_file():
        raise BackendUnavailable(f"weights file {path} not found; {EXPORT_HINT}")
    options = ort.SessionOptions()
    options.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), options, providers=_providers(ort, device))
    except BackendUnavailable:
        raise
    except Exception as exc:  # onnxruntime raises its own pybind types for foreign or broken files
        raise BackendUnavailable(f"weights file {path} is not a loadable ONNX model ({exc}); {EXPORT_HINT}") from None


def _boxes_to_original(boxes: np.ndarray, lb: Letterbox, shape: tuple[int, int]) -> np.ndarray:
    """Nx4 x1, y1, x2, y2 boxes from input pixels to original pixels, clipped to the image."""
    pad = np.array([lb.pad_x, lb.pad_y, lb.pad_x, lb.pad_y], np.float32)
    out = (boxes - pad) / lb.scale
    out[:, 0::2] = np.clip(out[:, 0::2], 0, shape[1])
    out[:, 1::2] = np.clip(out[:, 1::2], 0, shape[0])
    return out


def _prototypes_to_original(
    protos: np.ndarray, lb: Letterbox, input_hw: tuple[int, int], shape: tuple[int, int]
) -> np.ndarray:
    """HxWxnm prototypes at the original image size: upsampled to the input, letterbox cut off, resized."""
    hwc = np.ascontiguousarray(protos.transpose(1, 2, 0))
    upsampled = cv2.resize(hwc, (input_hw[1], input_hw[0]), interpolation=cv2.INTER_LINEAR).reshape(
        input_hw[0], input_hw[1], -1
    )
    inner = upsampled[lb.pad_y : lb.pad_y + lb.resized[0], lb.pad_x : lb.pad_x + lb.resized[1]]
    if lb.resized == shape:
        return inner
    return cv2.resize(inner, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR).reshape(shape[0], shape[1], -1)


def _decode_masks(coefficients: np.ndarray, protos: np.ndarray, boxes: np.ndarray, threshold: float) -> np.ndarray:
    """KxHxW bool masks: sigmoid(coefficients @ prototypes) > threshold inside each box, False outside."""
    height, width = protos.shape[:2]
    min_logit = np.log(threshold / (1.0 - threshold))  # sigmoid(x) > t exactly where x > log(t / (1 - t))
    masks = np.zeros((len(boxes), height, width), bool)
    for k, (coeff, box) in enumerate(zip(coefficients, boxes)):
        x0, y0, x1, y1 = np.ceil(box).astype(int)  # pixel c is inside when box[0] <= c < box[2]
        masks[k, y0:y1, x0:x1] = protos[y0:y1, x0:x1] @ coeff > min_logit
    return masks


def decode(
    output0: np.ndarray,
    output1: np.ndarray,
    lb: Letterbox,
    input_hw: tuple[int, int],
    shape: tuple[int, int],
    params: FastSAMParams,
) -> InstanceMasks:
    """Instance masks at the original ``shape`` (H, W) from one image's outputs ([C, A] and [nm, h, w])."""
    nm = output1.shape[0]
    nc = output0.shape[0] - 4 - nm
    pred = output0.T
    scores = pred[:, 4 : 4 + nc].max(axis=1)
    confident = scores > params.confidence
    pred, scores = pred[confident], scores[confident]
    cx, cy, w, h = pred[:, :4].T
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    keep = nms(boxes, scores, params.iou, params.max_masks)
    if keep.size == 0:
        return InstanceMasks(np.zeros((0, *shape), bool), np.zeros(0, np.float32))
    protos = _prototypes_to_original(output1.astype(np.float32), lb, input_hw, shape)
    masks = _decode_masks(
        pred[keep, 4 + nc :].astype(np.float32),
        protos,
        _boxes_to_original(boxes[keep], lb, shape),
        params.mask_threshold,
    )
    return InstanceMasks(masks, np.clip(scores[keep], 0.0, 1.0).astype(np.float32))


class FastSAMSegmentation:
    """Stage 5 with FastSAM: every instance mask of the image, from the ONNX export at ``config.weights``."""

    name = "fastsam"

    def __init__(self, config: BackendConfig, params: FastSAMParams = FastSAMParams()) -> None:
        self.params = params
        self._path = Path(config.weights) if config.weights is not None else None
        self._session = open_session(config.weights, config.device)
        self._input_name, self._input_hw = _input_signature(self._session, params, self._path)

    def segment(self, evidence: ImageEvidence) -> InstanceMasks:
        """Masks (K, H, W) bool at the size of ``evidence.rgb`` and their scores, highest first."""
        blob, lb = letterbox(evidence.rgb, self._input_hw, self.params.pad_value)
        output0, output1 = self._session.run(list(OUTPUTS), {self._input_name: blob})
        check_outputs(list(output0.shape), list(output1.shape), self._input_hw, self._path)
        return decode(output0[0], output1[0], lb, self._input_hw, evidence.rgb.shape[:2], self.params)
