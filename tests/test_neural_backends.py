"""The neural backends: U²-Net / U²-NetP load checkpoints with the public parameter names, FastSAM
decodes a known ONNX graph into masks at the right place of the original image."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from guider_viz.perception.backends import (
    BackendConfig,
    BackendUnavailable,
    ImageEvidence,
    make_saliency_backend,
    make_segmentation_backend,
)

PIP_HINT = "pip install 'guider-viz[neural]'"
HAS_TORCH = importlib.util.find_spec("torch") is not None
HAS_ORT = importlib.util.find_spec("onnxruntime") is not None and importlib.util.find_spec("onnx") is not None
needs_torch = pytest.mark.skipif(not HAS_TORCH, reason=f"PyTorch is not installed ({PIP_HINT})")
needs_ort = pytest.mark.skipif(not HAS_ORT, reason=f"onnxruntime / onnx are not installed ({PIP_HINT})")


def evidence(rgb: np.ndarray) -> ImageEvidence:
    """Evidence of an RGB image with no depth."""
    h, w = rgb.shape[:2]
    return ImageEvidence(rgb, np.zeros((h, w), np.float32), np.full((h, w), np.nan, np.float32), np.zeros((h, w), bool))


def random_image(h: int = 480, w: int = 640) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)


# ---------------------------------------------------------------- U²-Net

#: Names and shapes of a sample of the tensors in u2net.pth / u2netp.pth, written out from the U2NET
#: and U2NETP definitions of xuebinqin/U-2-Net model/u2net.py (RSU7(3, 32, 64), ..., side6 Conv2d(512, 1, 3)).
PUBLIC_KEYS = {
    "u2net": {
        "stage1.rebnconvin.conv_s1.weight": (64, 3, 3, 3),
        "stage1.rebnconvin.conv_s1.bias": (64,),
        "stage1.rebnconvin.bn_s1.running_mean": (64,),
        "stage1.rebnconv1.conv_s1.weight": (32, 64, 3, 3),
        "stage1.rebnconv7.conv_s1.weight": (32, 32, 3, 3),
        "stage1.rebnconv6d.conv_s1.weight": (32, 64, 3, 3),
        "stage1.rebnconv1d.conv_s1.weight": (64, 64, 3, 3),
        "stage2.rebnconvin.conv_s1.weight": (128, 64, 3, 3),
        "stage3.rebnconv5.conv_s1.weight": (64, 64, 3, 3),
        "stage4.rebnconv4.bn_s1.running_var": (128,),
        "stage5.rebnconv4.conv_s1.weight": (256, 256, 3, 3),
        "stage6.rebnconv1d.conv_s1.weight": (512, 512, 3, 3),
        "stage6.rebnconv1d.bn_s1.num_batches_tracked": (),
        "stage5d.rebnconvin.conv_s1.weight": (512, 1024, 3, 3),
        "stage4d.rebnconvin.conv_s1.weight": (256, 1024, 3, 3),
        "stage1d.rebnconv1d.conv_s1.weight": (64, 32, 3, 3),
        "side1.weight": (1, 64, 3, 3),
        "side3.weight": (1, 128, 3, 3),
        "side4.weight": (1, 256, 3, 3),
        "side6.weight": (1, 512, 3, 3),
        "side6.bias": (1,),
        "outconv.weight": (1, 6, 1, 1),
        "outconv.bias": (1,),
    },
    "u2netp": {
        "stage1.rebnconvin.conv_s1.weight": (64, 3, 3, 3),
        "stage1.rebnconv1.conv_s1.weight": (16, 64, 3, 3),
        "stage1.rebnconv1d.conv_s1.weight": (64, 32, 3, 3),
        "stage5d.rebnconvin.conv_s1.weight": (64, 128, 3, 3),
        "stage6.rebnconv1d.bn_s1.num_batches_tracked": (),
        "side3.weight": (1, 64, 3, 3),
        "side6.weight": (1, 64, 3, 3),
        "outconv.weight": (1, 6, 1, 1),
    },
}
#: Learnable values of U2NET / U2NETP (176.3 MB / 4.7 MB as float32 with the BatchNorm statistics).
PUBLIC_PARAMETER_COUNT = {"u2net": 44_009_869, "u2netp": 1_131_181}
#: RSU height L of every stage of the original (RSU7 ... RSU4, RSU4F has the names of RSU4).
RSU_HEIGHTS = {
    "stage1": 7,
    "stage2": 6,
    "stage3": 5,
    "stage4": 4,
    "stage5": 4,
    "stage6": 4,
    "stage5d": 4,
    "stage4d": 4,
    "stage3d": 5,
    "stage2d": 6,
    "stage1d": 7,
}


def public_key_set() -> set[str]:
    """Every key of the public checkpoints, by the naming of the original REBNCONV / RSU / U2NET modules."""
    keys = {f"side{i}.{p}" for i in range(1, 7) for p in ("weight", "bias")} | {"outconv.weight", "outconv.bias"}
    for stage, height in RSU_HEIGHTS.items():
        convs = (
            ["rebnconvin"]
            + [f"rebnconv{i}" for i in range(1, height + 1)]
            + [f"rebnconv{i}d" for i in range(1, height)]
        )
        for conv in convs:
            keys |= {f"{stage}.{conv}.conv_s1.{p}" for p in ("weight", "bias")}
            keys |= {
                f"{stage}.{conv}.bn_s1.{p}"
                for p in ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")
            }
    return keys


@pytest.fixture(scope="module")
def models():
    """A seeded random U²-Net and U²-NetP (built once per module)."""
    import torch

    from guider_viz.perception.neural.u2net import build_u2net

    torch.manual_seed(0)
    return {variant: build_u2net(variant).eval() for variant in ("u2net", "u2netp")}


def save(state: dict, path: Path) -> Path:
    import torch

    torch.save(state, path)
    return path


@needs_torch
@pytest.mark.parametrize("variant", ["u2net", "u2netp"])
def test_state_dict_has_the_public_checkpoint_names_and_shapes(models, variant):
    state = models[variant].state_dict()
    assert set(state) == public_key_set()
    assert len(state) == 798
    assert {k: tuple(state[k].shape) for k in PUBLIC_KEYS[variant]} == PUBLIC_KEYS[variant]
    assert sum(p.numel() for p in models[variant].parameters()) == PUBLIC_PARAMETER_COUNT[variant]


@needs_torch
@pytest.mark.parametrize("variant", ["u2net", "u2netp"])
@pytest.mark.parametrize("prefix", ["", "module."])
def test_backend_loads_a_saved_checkpoint_and_runs_it(models, variant, prefix, tmp_path):
    import torch

    from guider_viz.perception.neural.u2net import postprocess, preprocess

    model = models[variant]
    path = save({prefix + k: v for k, v in model.state_dict().items()}, tmp_path / f"{variant}.pth")
    backend = make_saliency_backend(BackendConfig(variant, weights=path))
    rgb = random_image()
    out = backend.saliency(evidence(rgb))
    assert backend.name == variant
    assert out.shape == (480, 640) and out.dtype == np.float32
    assert out.min() >= 0.0 and out.max() <= 1.0 and out.max() - out.min() > 0.5
    with torch.inference_mode():
        direct = postprocess(model(torch.from_numpy(preprocess(rgb)))[0][0, 0].numpy(), (480, 640))
    np.testing.assert_allclose(out, direct, atol=1e-5)


#: d0 ... d6 of U2NETP at pixels (0, 0), (36, 44), (71, 87), (10, 60) and their means, for the weights of
#: golden_state() on the 72x88 input of test_forward_matches_the_original, computed with the original
#: model/u2net.py (xuebinqin/U-2-Net at 04bd5f1) under PyTorch 2.13: pins the wiring that names cannot
#: (concatenation order, dilations, pooling and upsampling at odd sizes).
GOLDEN_U2NETP = [
    (0.429583, 0.512900, 0.552147, 0.473812, 0.469474),
    (0.443420, 0.137917, 0.447545, 0.092353, 0.144223),
    (0.497983, 0.345809, 0.216974, 0.335805, 0.318239),
    (0.590497, 0.424276, 0.408683, 0.508844, 0.476881),
    (0.461279, 0.430250, 0.494163, 0.427738, 0.472003),
    (0.597130, 0.496033, 0.536729, 0.472950, 0.533744),
    (0.568079, 0.800575, 0.621884, 0.623630, 0.665202),
]


def golden_state(state: dict) -> dict:
    """Deterministic weights from numpy's seeded generator, drawn in sorted key order."""
    import torch

    rng = np.random.default_rng(7)
    out = {}
    for k in sorted(state):
        shape = tuple(state[k].shape)
        if k.endswith("num_batches_tracked"):
            out[k] = torch.tensor(0)
            continue
        if len(shape) == 4:
            value = rng.normal(0, 1 / np.sqrt(np.prod(shape[1:])), shape)
        elif k.endswith("running_var"):
            value = rng.uniform(0.5, 2.0, shape)
        elif k.endswith("bn_s1.weight"):
            value = rng.uniform(0.5, 1.5, shape)
        else:
            value = rng.normal(0, 0.1, shape)
        out[k] = torch.from_numpy(value.astype(np.float32))
    return out


@needs_torch
def test_forward_matches_the_original():
    import torch

    from guider_viz.perception.neural.u2net import build_u2net

    model = build_u2net("u2netp").eval()
    model.load_state_dict(golden_state(model.state_dict()))
    x = torch.from_numpy(np.random.default_rng(8).normal(0, 1, (1, 3, 72, 88)).astype(np.float32))
    with torch.inference_mode():
        outputs = model(x)
    assert len(outputs) == 7 and all(d.shape == (1, 1, 72, 88) for d in outputs)
    found = [
        [float(d[0, 0, y, x_]) for y, x_ in ((0, 0), (36, 44), (71, 87), (10, 60))] + [float(d.mean())] for d in outputs
    ]
    np.testing.assert_allclose(found, GOLDEN_U2NETP, atol=2e-5)


@needs_torch
def test_preprocess_divides_by_the_maximum_and_normalises_as_the_original():
    from guider_viz.perception.neural.u2net import preprocess

    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[:] = (128, 64, 0)  # the maximum, 128, becomes 1
    x = preprocess(rgb)
    assert x.shape == (1, 3, 320, 320) and x.dtype == np.float32
    expected = [(1.0 - 0.485) / 0.229, (0.5 - 0.456) / 0.224, (0.0 - 0.406) / 0.225]
    np.testing.assert_allclose(x[0, :, 100, 200], expected, rtol=1e-5)


def known_state(model, outconv_bias: float = 0.0) -> dict:
    """Weights that copy the red channel through stage1 -> stage1d -> side1 -> outconv, all else zero."""
    state = {k: v.clone() for k, v in model.state_dict().items()}
    for k, v in state.items():
        v.fill_(1.0 if k.endswith(("bn_s1.weight", "running_var")) else 0)
    state["outconv.bias"].fill_(outconv_bias)
    if outconv_bias == 0.0:
        state["stage1.rebnconvin.conv_s1.weight"][0, 0, 1, 1] = 1.0  # red, normalised, ReLU
        state["stage1d.rebnconvin.conv_s1.weight"][0, 64, 1, 1] = 1.0  # stage1's output follows 64 decoder channels
        state["side1.weight"][0, 0, 1, 1] = 1.0
        state["outconv.weight"][0, 0, 0, 0] = 1.0
    return state


@needs_torch
def test_known_weights_give_the_known_map(models, tmp_path):
    path = save(known_state(models["u2netp"]), tmp_path / "u2netp.pth")
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[:, :320] = (255, 0, 0)
    rgb[:, 320:] = (0, 0, 255)  # blue, so an image read as BGR gives the opposite map
    out = make_saliency_backend(BackendConfig("u2netp", weights=path)).saliency(evidence(rgb))
    np.testing.assert_allclose(out[:, :310], 1.0, atol=1e-5)
    np.testing.assert_allclose(out[:, 330:], 0.0, atol=1e-5)


@needs_torch
def test_a_flat_map_is_returned_unnormalised(models, tmp_path):
    path = save(known_state(models["u2netp"], outconv_bias=2.0), tmp_path / "u2netp.pth")
    out = make_saliency_backend(BackendConfig("u2netp", weights=path)).saliency(evidence(random_image()))
    np.testing.assert_allclose(out, 1.0 / (1.0 + np.exp(-2.0)), atol=1e-6)


@needs_torch
def test_legacy_checkpoint_without_batchnorm_counters_loads(models, tmp_path):
    """PyTorch 0.4.0 (the original's version) saved no num_batches_tracked buffers, in the pre-zip format."""
    import torch

    state = {k: v for k, v in models["u2netp"].state_dict().items() if not k.endswith("num_batches_tracked")}
    torch.save(state, tmp_path / "u2netp.pth", _use_new_zipfile_serialization=False)
    backend = make_saliency_backend(BackendConfig("u2netp", weights=tmp_path / "u2netp.pth"))
    assert backend.saliency(evidence(random_image(48, 64))).shape == (48, 64)


def renamed(state: dict) -> dict:
    state = dict(state)
    state["side6.weights"] = state.pop("side6.weight")
    return state


def reshaped(state: dict) -> dict:
    import torch

    return {**state, "outconv.weight": torch.zeros(1, 5, 1, 1)}


@needs_torch
@pytest.mark.parametrize(
    ("corrupt", "expected"),
    [
        (renamed, ["missing keys side6.weight", "unexpected keys side6.weights"]),
        (reshaped, ["outconv.weight is [1, 5, 1, 1] in the file but [1, 6, 1, 1] in the model"]),
    ],
)
def test_mismatched_checkpoint_is_rejected_naming_the_key(models, tmp_path, corrupt, expected):
    path = save(corrupt(models["u2netp"].state_dict()), tmp_path / "u2netp.pth")
    with pytest.raises(BackendUnavailable) as error:
        make_saliency_backend(BackendConfig("u2netp", weights=path))
    for text in expected:
        assert text in str(error.value)
    assert "does not fit the u2netp architecture" in str(error.value)


@needs_torch
def test_checkpoint_of_the_other_variant_says_so(models, tmp_path):
    path = save(models["u2netp"].state_dict(), tmp_path / "u2netp.pth")
    with pytest.raises(BackendUnavailable, match='it is a u2netp checkpoint: set backend = "u2netp"'):
        make_saliency_backend(BackendConfig("u2net", weights=path))


@needs_torch
@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (None, "needs a weights file: download u2net.pth from https://github.com/xuebinqin/U-2-Net"),
        ("missing", "not found; download u2net.pth"),
        (b"this is not a checkpoint", "is not a PyTorch state dict"),
        ("tensor", "holds a Tensor, not a state dict"),
    ],
)
def test_missing_or_unreadable_weights_are_reported(tmp_path, content, expected):
    import torch

    path = tmp_path / "u2net.pth"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content == "tensor":
        torch.save(torch.zeros(3), path)
    with pytest.raises(BackendUnavailable, match=expected) as error:
        make_saliency_backend(BackendConfig("u2net", weights=None if content is None else path))
    assert "[perception.saliency]" in str(error.value)


@needs_torch
@pytest.mark.parametrize(("device", "expected"), [("cuda", "sees no CUDA GPU"), ("gpu0", "device 'gpu0'")])
def test_unusable_device_is_reported(models, tmp_path, monkeypatch, device, expected):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    path = save(models["u2netp"].state_dict(), tmp_path / "u2netp.pth")
    with pytest.raises(BackendUnavailable, match=expected):
        make_saliency_backend(BackendConfig("u2netp", weights=path, device=device))


@pytest.mark.parametrize("variant", ["u2net", "u2netp"])
def test_u2net_without_torch_asks_for_the_extra(tmp_path, monkeypatch, variant):
    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(BackendUnavailable, match=re.escape(f"the {variant} backend needs PyTorch: {PIP_HINT}")):
        make_saliency_backend(BackendConfig(variant, weights=tmp_path / f"{variant}.pth"))


def test_importing_the_neural_modules_needs_neither_torch_nor_onnxruntime():
    # A finder that refuses the extras (not sys.modules[...] = None: scipy probes sys.modules for torch).
    code = (
        "import sys\n"
        "class Refuse:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('torch', 'onnxruntime', 'onnx'):\n"
        "            raise ModuleNotFoundError(name)\n"
        "sys.meta_path.insert(0, Refuse())\n"
        "import guider_viz.perception.neural.u2net, guider_viz.perception.neural.fastsam\n"
        "assert 'torch' not in sys.modules and 'onnxruntime' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# ---------------------------------------------------------------- FastSAM

ANCHORS = 8400  # a 640x640 YOLOv8 export: 80² + 40² + 20² anchors
NM = 32


@dataclass(frozen=True)
class Case:
    """An original image size, the letterbox into 640x640 worked out by hand, and three objects on it."""

    shape: tuple[int, int]  # (H, W) of the original image
    scale: float  # input pixels per original pixel
    pad: tuple[int, int]  # (x, y) border of the letterbox
    disc: tuple[float, float, float]  # object A's mask: centre x, y and radius (original pixels)
    box_a: tuple[int, int, int, int]  # object A's box, around the disc
    region_b: tuple[int, int, int, int]  # where object B's prototype is on, larger than its box
    box_b: tuple[int, int, int, int]  # object B's box, which cuts its mask
    box_weak: tuple[int, int, int, int]  # a box below the confidence threshold


CASES = [
    Case(
        (480, 640),
        1.0,
        (0, 80),
        (200, 150, 60),
        (130, 80, 270, 220),
        (330, 230, 630, 470),
        (400, 300, 560, 420),
        (20, 300, 120, 420),
    ),
    Case(
        (320, 240),
        2.0,
        (80, 0),
        (80, 90, 30),
        (45, 55, 115, 125),
        (120, 180, 235, 315),
        (140, 200, 220, 300),
        (10, 200, 60, 300),
    ),
]
# (anchor, box name, x shift, score, prototype channel): A, A's duplicate 3 px to the right, B, the weak box
DETECTIONS = [
    (17, "box_a", 0, 0.9, 0),
    (4000, "box_a", 3, 0.7, 0),
    (8399, "box_b", 0, 0.8, 1),
    (123, "box_weak", 0, 0.3, 2),
]


def fastsam_outputs(case: Case) -> tuple[np.ndarray, np.ndarray]:
    """output0 [1, 37, 8400] and output1 [1, 32, 160, 160] of the case, in letterboxed input coordinates."""
    sx, (px, py) = case.scale, case.pad
    centres = np.arange(160) * 4 + 2.0  # input coordinate of each prototype pixel's centre (pixel i spans [i, i+1))
    x = (centres[None, :] - px) / sx
    y = (centres[:, None] - py) / sx
    protos = np.zeros((NM, 160, 160), np.float32)
    cx, cy, r = case.disc
    protos[0] = np.where((x - cx) ** 2 + (y - cy) ** 2 <= r**2, 8.0, -8.0)
    x0, y0, x1, y1 = case.region_b
    protos[1] = np.where((x >= x0) & (x < x1) & (y >= y0) & (y < y1), 8.0, -8.0)
    protos[2] = 8.0
    out0 = np.zeros((4 + 1 + NM, ANCHORS), np.float32)
    for anchor, box, shift, score, channel in DETECTIONS:
        bx0, by0, bx1, by1 = getattr(case, box)
        bx0, bx1 = bx0 + shift, bx1 + shift
        out0[:4, anchor] = ((bx0 + bx1) / 2 * sx + px, (by0 + by1) / 2 * sx + py, (bx1 - bx0) * sx, (by1 - by0) * sx)
        out0[4, anchor] = score
        out0[5 + channel, anchor] = 1.0
    return out0[None], protos[None]


def write_graph(path: Path, outputs: dict[str, np.ndarray], input_shape=(1, 3, 640, 640)) -> Path:
    """An ONNX graph with FastSAM's signature whose outputs are constants (plus 0 x mean(images))."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes = [
        helper.make_node("ReduceMean", ["images"], ["mean"], keepdims=0),
        helper.make_node("Constant", [], ["zero"], value=numpy_helper.from_array(np.array(0, np.float32))),
        helper.make_node("Mul", ["mean", "zero"], ["nothing"]),
    ]
    for name, value in outputs.items():
        nodes.append(helper.make_node("Constant", [], [f"{name}_value"], value=numpy_helper.from_array(value)))
        nodes.append(helper.make_node("Add", [f"{name}_value", "nothing"], [name]))
    inputs = [helper.make_tensor_value_info("images", TensorProto.FLOAT, input_shape)]
    results = [helper.make_tensor_value_info(n, TensorProto.FLOAT, v.shape) for n, v in outputs.items()]
    graph = helper.make_graph(nodes, "fastsam_stub", inputs, results)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def segment(path: Path, shape: tuple[int, int], params=None):
    from guider_viz.perception.neural.fastsam import FastSAMSegmentation

    config = BackendConfig("fastsam", weights=path)
    backend = make_segmentation_backend(config) if params is None else FastSAMSegmentation(config, params)
    return backend.segment(evidence(random_image(*shape)))


def box_mask(shape: tuple[int, int], box: tuple[int, int, int, int]) -> np.ndarray:
    mask = np.zeros(shape, bool)
    mask[box[1] : box[3], box[0] : box[2]] = True
    return mask


@needs_ort
@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c.shape[0]}x{c.shape[1]}")
def test_fastsam_masks_land_in_original_coordinates(tmp_path, case):
    out0, out1 = fastsam_outputs(case)
    result = segment(write_graph(tmp_path / "fastsam.onnx", {"output0": out0, "output1": out1}), case.shape)
    h, w = case.shape
    assert result.masks.shape == (2, h, w) and result.masks.dtype == bool
    assert result.scores.dtype == np.float32
    np.testing.assert_allclose(result.scores, [0.9, 0.8], atol=1e-6)  # duplicate (NMS) and weak box gone
    mask_a, mask_b = result.masks
    yy, xx = np.mgrid[:h, :w]
    cx, cy, r = case.disc
    disc = (xx + 0.5 - cx) ** 2 + (yy + 0.5 - cy) ** 2 <= r**2
    assert (mask_a & disc).sum() / (mask_a | disc).sum() > 0.95
    assert abs(xx[mask_a].mean() + 0.5 - cx) < 1.0 and abs(yy[mask_a].mean() + 0.5 - cy) < 1.0
    assert not (mask_a & ~box_mask(case.shape, case.box_a)).any()
    np.testing.assert_array_equal(mask_b, box_mask(case.shape, case.box_b))  # the box cuts B's larger prototype


@needs_ort
@pytest.mark.parametrize(
    ("params", "scores"),
    [
        ({"max_masks": 1}, [0.9]),
        ({"confidence": 0.2}, [0.9, 0.8, 0.3]),
        ({"iou": 0.99}, [0.9, 0.8, 0.7]),  # the duplicate overlaps A with IoU 0.958
    ],
)
def test_fastsam_thresholds_and_cap(tmp_path, params, scores):
    from guider_viz.perception.neural.fastsam import FastSAMParams

    case = CASES[0]
    out0, out1 = fastsam_outputs(case)
    path = write_graph(tmp_path / "fastsam.onnx", {"output0": out0, "output1": out1})
    result = segment(path, case.shape, FastSAMParams(**params))
    np.testing.assert_allclose(result.scores, scores, atol=1e-6)
    if params.get("confidence"):
        np.testing.assert_array_equal(result.masks[2], box_mask(case.shape, case.box_weak))


def test_letterbox_pads_with_grey_and_keeps_the_aspect_ratio():
    from guider_viz.perception.neural.fastsam import Letterbox, letterbox

    rgb = random_image(480, 640)
    blob, lb = letterbox(rgb, (640, 640))
    assert blob.shape == (1, 3, 640, 640) and blob.dtype == np.float32
    assert lb == Letterbox(1.0, 0, 80, (480, 640))
    np.testing.assert_allclose(blob[0, :, :80], 114 / 255)
    np.testing.assert_allclose(blob[0, :, 560:], 114 / 255)
    np.testing.assert_allclose(blob[0, :, 80:560], rgb.transpose(2, 0, 1) / 255, atol=1e-6)
    _, lb = letterbox(random_image(320, 240), (640, 640))
    assert lb == Letterbox(2.0, 80, 0, (640, 480))


@needs_ort
@pytest.mark.parametrize(
    ("outputs", "input_shape", "expected"),
    [
        (
            {"output0": np.zeros((1, 37, ANCHORS), np.float32), "protos": np.zeros((1, 32, 160, 160), np.float32)},
            (1, 3, 640, 640),
            "no output 'output1'",
        ),
        (
            {"output0": np.zeros((1, 20, ANCHORS), np.float32), "output1": np.zeros((1, 32, 160, 160), np.float32)},
            (1, 3, 640, 640),
            r"output 'output0' has shape \[1, 20, 8400\]",
        ),
        (
            {"output0": np.zeros((1, 37, ANCHORS), np.float32), "output1": np.zeros((1, 32, 80, 80), np.float32)},
            (1, 3, 640, 640),
            r"output 'output1' has shape \[1, 32, 80, 80\]",
        ),
        (
            {"output0": np.zeros((1, 37, ANCHORS), np.float32), "output1": np.zeros((1, 32, 160, 160), np.float32)},
            (1, 640, 640, 3),
            "a FastSAM export has one input 'images'",
        ),
    ],
)
def test_fastsam_graph_with_wrong_signature_is_rejected(tmp_path, outputs, input_shape, expected):
    path = write_graph(tmp_path / "bad.onnx", outputs, input_shape)
    with pytest.raises(BackendUnavailable, match=expected):
        make_segmentation_backend(BackendConfig("fastsam", weights=path))


@needs_ort
@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (None, "needs an ONNX export of FastSAM"),
        ("missing", "not found; download FastSAM-s.pt"),
        (b"not onnx at all", "is not a loadable ONNX model"),
    ],
)
def test_fastsam_missing_or_unreadable_weights_are_reported(tmp_path, content, expected):
    path = tmp_path / "fastsam.onnx"
    if isinstance(content, bytes):
        path.write_bytes(content)
    with pytest.raises(BackendUnavailable, match=expected) as error:
        make_segmentation_backend(BackendConfig("fastsam", weights=None if content is None else path))
    assert "yolo export model=FastSAM-s.pt format=onnx" in str(error.value)


@needs_ort
def test_fastsam_cuda_without_the_gpu_provider_is_reported(tmp_path, monkeypatch):
    import onnxruntime

    monkeypatch.setattr(onnxruntime, "get_available_providers", lambda: ["CPUExecutionProvider"])
    out0, out1 = fastsam_outputs(CASES[0])
    path = write_graph(tmp_path / "fastsam.onnx", {"output0": out0, "output1": out1})
    with pytest.raises(BackendUnavailable, match="no CUDAExecutionProvider; pip install onnxruntime-gpu"):
        make_segmentation_backend(BackendConfig("fastsam", weights=path, device="cuda"))


def test_fastsam_without_onnxruntime_asks_for_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    with pytest.raises(BackendUnavailable, match=re.escape(f"the fastsam backend needs onnxruntime: {PIP_HINT}")):
        make_segmentation_backend(BackendConfig("fastsam", weights=tmp_path / "fastsam.onnx"))
