"""U²-Net and U²-NetP saliency (Qin et al., 2020) in PyTorch, loading the public checkpoints.

The network follows model/u2net.py of xuebinqin/U-2-Net module for module and name for name,
so ``u2net.pth`` and ``u2netp.pth`` load with ``strict=True``; preprocessing (320x320, divide
by the maximum, ImageNet normalisation) and the min-max normalised output d0 follow the
repository's u2net_test.py. torch is imported only when a backend or a network is built.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from guider_viz.perception.backends import BackendConfig, BackendUnavailable, ImageEvidence

if TYPE_CHECKING:
    import torch

INPUT_SIZE = 320  # side of the square the network sees (RescaleT(320) in the original)
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
REPOSITORY = "https://github.com/xuebinqin/U-2-Net"
INSTALL_HINT = "pip install 'guider-viz[neural]'"


@dataclass(frozen=True)
class RSUSpec:
    """One residual U-block RSU-L: its height, whether it is the dilated 4F kind, its channels."""

    height: int  # L: encoder convolutions rebnconv1..rebnconvL (7 for RSU-7 ... 4 for RSU-4 / RSU-4F)
    in_ch: int  # channels entering rebnconvin
    mid_ch: int  # channels inside the U
    out_ch: int  # channels of rebnconvin and of the block's output
    dilated: bool = False  # RSU-4F: dilations 1, 2, 4, 8 instead of pooling, every level at full size


@dataclass(frozen=True)
class U2NetSpec:
    """The eleven RSU blocks of a U²-Net; the six side convolutions follow from their channels."""

    encoder: tuple[RSUSpec, ...]  # stage1 ... stage6
    decoder: tuple[RSUSpec, ...]  # stage5d ... stage1d

    @property
    def side_channels(self) -> tuple[int, ...]:
        """Input channels of side1..side6: the outputs of stage1d..stage5d, then of stage6."""
        return tuple(s.out_ch for s in reversed(self.decoder)) + (self.encoder[-1].out_ch,)


#: The two variants of the original model/u2net.py (U2NET and U2NETP).
ARCHITECTURES = {
    "u2net": U2NetSpec(
        encoder=(
            RSUSpec(7, 3, 32, 64),
            RSUSpec(6, 64, 32, 128),
            RSUSpec(5, 128, 64, 256),
            RSUSpec(4, 256, 128, 512),
            RSUSpec(4, 512, 256, 512, True),
            RSUSpec(4, 512, 256, 512, True),
        ),
        decoder=(
            RSUSpec(4, 1024, 256, 512, True),
            RSUSpec(4, 1024, 128, 256),
            RSUSpec(5, 512, 64, 128),
            RSUSpec(6, 256, 32, 64),
            RSUSpec(7, 128, 16, 64),
        ),
    ),
    "u2netp": U2NetSpec(
        encoder=(
            RSUSpec(7, 3, 16, 64),
            RSUSpec(6, 64, 16, 64),
            RSUSpec(5, 64, 16, 64),
            RSUSpec(4, 64, 16, 64),
            RSUSpec(4, 64, 16, 64, True),
            RSUSpec(4, 64, 16, 64, True),
        ),
        decoder=(
            RSUSpec(4, 128, 16, 64, True),
            RSUSpec(4, 128, 16, 64),
            RSUSpec(5, 128, 16, 64),
            RSUSpec(6, 128, 16, 64),
            RSUSpec(7, 128, 16, 64),
        ),
    ),
}


def require_torch(backend: str) -> Any:
    """The torch module, or BackendUnavailable with the pip command when it is not installed."""
    try:
        import torch
    except ImportError as exc:
        raise BackendUnavailable(f"the {backend} backend needs PyTorch: {INSTALL_HINT} ({exc})") from None
    return torch


@functools.cache
def _network_class() -> type:
    """The torch module classes, defined on first use so that importing this file needs no torch."""
    import torch
    from torch import nn
    from torch.nn import functional as F

    def upsample_like(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return F.interpolate(x, size=like.shape[2:], mode="bilinear", align_corners=False)

    def pool(x: torch.Tensor) -> torch.Tensor:
        return F.max_pool2d(x, 2, stride=2, ceil_mode=True)

    class REBNConv(nn.Module):
        """3x3 convolution (dilated), batch norm, ReLU: the original REBNCONV."""

        def __init__(self, in_ch: int, out_ch: int, dilation: int) -> None:
            super().__init__()
            self.conv_s1 = nn.Conv2d(in_ch, out_ch, 3, padding=dilation, dilation=dilation)
            self.bn_s1 = nn.BatchNorm2d(out_ch)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return F.relu(self.bn_s1(self.conv_s1(x)))

    class RSU(nn.Module):
        """RSU-L (RSU7 ... RSU4) or RSU-4F, with the original's attribute names."""

        def __init__(self, spec: RSUSpec) -> None:
            super().__init__()
            L, mid = spec.height, spec.mid_ch
            rates = [2**i for i in range(L)] if spec.dilated else [1] * (L - 1) + [2]
            self.pooled = not spec.dilated
            self.rebnconvin = REBNConv(spec.in_ch, spec.out_ch, 1)
            self.rebnconv1 = REBNConv(spec.out_ch, mid, 1)
            for i in range(2, L + 1):
                setattr(self, f"rebnconv{i}", REBNConv(mid, mid, rates[i - 1]))
            for i in range(L - 1, 0, -1):
                setattr(self, f"rebnconv{i}d", REBNConv(2 * mid, spec.out_ch if i == 1 else mid, rates[i - 1]))
            self.down = tuple(getattr(self, f"rebnconv{i}") for i in range(1, L + 1))
            self.up = tuple(getattr(self, f"rebnconv{i}d") for i in range(L - 1, 0, -1))

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            hxin = self.rebnconvin(x)
            skips = [self.down[0](hxin)]
            for conv in self.down[1:-1]:
                skips.append(conv(pool(skips[-1]) if self.pooled else skips[-1]))
            h = self.down[-1](skips[-1])
            for conv, level in zip(self.up, range(len(skips), 0, -1)):
                h = conv(torch.cat((h, skips[level - 1]), 1))
                if self.pooled and level > 1:
                    h = upsample_like(h, skips[level - 2])
            return h + hxin

    class U2Net(nn.Module):
        """U2NET / U2NETP: six encoder stages, five decoder stages, six side outputs and their fusion."""

        def __init__(self, spec: U2NetSpec) -> None:
            super().__init__()
            for i, s in enumerate(spec.encoder, 1):
                setattr(self, f"stage{i}", RSU(s))
            for i, s in zip(range(len(spec.decoder), 0, -1), spec.decoder):
                setattr(self, f"stage{i}d", RSU(s))
            for i, c in enumerate(spec.side_channels, 1):
                setattr(self, f"side{i}", nn.Conv2d(c, 1, 3, padding=1))
            self.outconv = nn.Conv2d(len(spec.side_channels), 1, 1)
            self.encoder = tuple(getattr(self, f"stage{i}") for i in range(1, len(spec.encoder) + 1))
            self.decoder = tuple(getattr(self, f"stage{i}d") for i in range(len(spec.decoder), 0, -1))
            self.sides = tuple(getattr(self, f"side{i}") for i in range(1, len(spec.side_channels) + 1))

        def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
            """Sigmoid maps (d0 fused, d1 ... d6 sides), each Bx1xHxW at the input size."""
            skips = [self.encoder[0](x)]
            for stage in self.encoder[1:]:
                skips.append(stage(pool(skips[-1])))
            h, decoded = skips[-1], []
            for stage, skip in zip(self.decoder, reversed(skips[:-1])):
                h = stage(torch.cat((upsample_like(h, skip), skip), 1))
                decoded.append(h)
            features = decoded[::-1] + [skips[-1]]
            d1, *rest = (side(f) for side, f in zip(self.sides, features))
            sides = [d1] + [upsample_like(d, d1) for d in rest]
            d0 = self.outconv(torch.cat(sides, 1))
            return tuple(torch.sigmoid(d) for d in (d0, *sides))

    return U2Net


def build_u2net(variant: str = "u2net", device: str = "cpu") -> torch.nn.Module:
    """A randomly initialised U²-Net ("u2net") or U²-NetP ("u2netp") on ``device`` ("meta": no memory)."""
    torch = require_torch(variant)
    with torch.device(device):
        return _network_class()(ARCHITECTURES[variant])


def weights_hint(variant: str) -> str:
    """Where a user gets the checkpoint of ``variant`` and how to name it in the config."""
    return (
        f"download {variant}.pth from {REPOSITORY} and set [perception.saliency] "
        f'backend = "{variant}", weights = "/path/to/{variant}.pth"'
    )


def read_state_dict(path: Path | None, variant: str) -> dict[str, torch.Tensor]:
    """The tensors of a checkpoint file, ``module.`` prefixes (nn.DataParallel) stripped."""
    torch = require_torch(variant)
    if path is None:
        raise BackendUnavailable(f"the {variant} backend needs a weights file: {weights_hint(variant)}")
    path = Path(path)
    if not path.is_file():
        raise BackendUnavailable(f"weights file {path} not found; {weights_hint(variant)}")
    try:
        loaded = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for foreign or corrupt files
        raise BackendUnavailable(
            f"weights file {path} is not a PyTorch state dict ({exc}); {weights_hint(variant)}"
        ) from None
    if not isinstance(loaded, Mapping) or not all(isinstance(v, torch.Tensor) for v in loaded.values()):
        raise BackendUnavailable(
            f"weights file {path} holds a {type(loaded).__name__}, not a state dict of tensors; {weights_hint(variant)}"
        )
    return {k.removeprefix("module."): v for k, v in loaded.items()}


def _mismatch(expected: Mapping[str, Any], found: Mapping[str, Any]) -> list[str]:
    """What keeps ``found`` from loading into a model whose state dict is ``expected`` (empty if nothing)."""

    def listed(keys: list[str]) -> str:
        return ", ".join(keys[:5]) + (f" and {len(keys) - 5} more" if len(keys) > 5 else "")

    missing = [k for k in expected if k not in found]
    unexpected = [k for k in found if k not in expected]
    shapes = [
        f"{k} is {list(found[k].shape)} in the file but {list(expected[k].shape)} in the model"
        for k in expected
        if k in found and found[k].shape != expected[k].shape
    ]
    return (
        ([f"missing keys {listed(missing)}"] if missing else [])
        + ([f"unexpected keys {listed(unexpected)}"] if unexpected else [])
        + ([f"wrong shapes: {listed(shapes)}"] if shapes else [])
    )


def _other_variant(state: Mapping[str, Any], variant: str) -> str | None:
    """The other variant whose architecture ``state`` fits exactly, if any."""
    for other in ARCHITECTURES:
        if other != variant and not _mismatch(build_u2net(other, "meta").state_dict(), state):
            return other
    return None


def load_u2net(variant: str, path: Path | None, device: str = "cpu") -> torch.nn.Module:
    """The network of ``variant`` with the weights of ``path`` (strict), in eval mode on ``device``."""
    torch = require_torch(variant)
    state = read_state_dict(path, variant)
    model = build_u2net(variant, "meta")
    expected = model.state_dict()
    for key in expected:  # checkpoints saved by PyTorch 0.4.0 have no BatchNorm step counters
        if key.endswith(".num_batches_tracked"):
            state.setdefault(key, torch.tensor(0, dtype=torch.long))
    problems = _mismatch(expected, state)
    if problems:
        other = _other_variant(state, variant)
        hint = f'it is a {other} checkpoint: set backend = "{other}"' if other else weights_hint(variant)
        raise BackendUnavailable(
            f"weights file {path} does not fit the {variant} architecture ({'; '.join(problems)}); {hint}"
        )
    model.load_state_dict(state, strict=True, assign=True)
    return model.float().to(device).eval()


def resolve_device(device: str, backend: str) -> torch.device:
    """The torch device named in the config, or BackendUnavailable saying why it cannot be used."""
    torch = require_torch(backend)
    try:
        resolved = torch.device(device)
    except RuntimeError as exc:
        raise BackendUnavailable(
            f'device {device!r} of the {backend} backend is not a torch device ({exc}); use "cpu" or "cuda"'
        ) from None
    if resolved.type not in ("cpu", "cuda"):
        raise BackendUnavailable(f'device {device!r} of the {backend} backend is not supported; use "cpu" or "cuda"')
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise BackendUnavailable(
            f"the {backend} backend was asked for device {device!r} but PyTorch "
            f"{torch.__version__} sees no CUDA GPU; set [perception.saliency] "
            'device = "cpu" or install a CUDA build of PyTorch'
        )
    return resolved


def preprocess(rgb: np.ndarray) -> np.ndarray:
    """The 1x3x320x320 float32 network input of an HxWx3 uint8 RGB image, as in u2net_test.py."""
    image = cv2.resize(rgb.astype(np.float32), (INPUT_SIZE, INPUT_SIZE), interpolation=cv2.INTER_LINEAR)
    peak = float(image.max())
    if peak > 0:
        image = image / np.float32(peak)
    image = (image - IMAGENET_MEAN) / IMAGENET_STD
    return np.ascontiguousarray(image.transpose(2, 0, 1)[None], dtype=np.float32)


def postprocess(d0: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """The fused map d0 min-max normalised (a flat map is kept as is) and resized to ``shape`` (H, W)."""
    lo, hi = float(d0.min()), float(d0.max())
    normalised = (d0 - lo) / (hi - lo) if hi > lo else d0
    resized = cv2.resize(normalised.astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    return np.clip(resized, 0.0, 1.0).astype(np.float32)


class U2NetSaliency:
    """Stage 4 with U²-Net: the fused output d0 of the network loaded from ``config.weights``."""

    name = "u2net"

    def __init__(self, config: BackendConfig) -> None:
        self._device = resolve_device(config.device, self.name)
        self._model = load_u2net(self.name, config.weights, str(self._device))

    def saliency(self, evidence: ImageEvidence) -> np.ndarray:
        """HxW float32 saliency in [0, 1] at the size of ``evidence.rgb``."""
        import torch

        x = torch.from_numpy(preprocess(evidence.rgb)).to(self._device)
        with torch.inference_mode():
            d0 = self._model(x)[0][0, 0].float().cpu().numpy()
        return postprocess(d0, evidence.rgb.shape[:2])


class U2NetPSaliency(U2NetSaliency):
    """Stage 4 with the small U²-NetP (u2netp.pth, 4.7 MB)."""

    name = "u2netp"
