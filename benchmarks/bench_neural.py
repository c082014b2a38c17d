"""Median time per 640x480 frame of the neural backends, beside the paper's Table I stage times.

U²-Net and U²-NetP run with random weights (the time does not depend on their values), saved and
loaded through the real backend. FastSAM has no public ONNX file here, so the FastSAM row times a
YOLOv8-seg network of FastSAM-s's (or -x's) layout and size, randomly initialised, exported with
torch.onnx.export and run by the real backend; with random weights nearly every anchor passes the
confidence threshold, so decoding always produces the maximum number of masks (a worst case).
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from guider_viz.perception.backends import BackendConfig, BackendUnavailable, ImageEvidence
from guider_viz.perception.neural.fastsam import FastSAMSegmentation, open_session
from guider_viz.perception.neural.u2net import U2NetPSaliency, U2NetSaliency, build_u2net

PAPER = {"u2net": (0.370, 0.404), "fastsam": (2.007, 1.894)}  # Table I, stages 4 and 5: mean / median s
SIZES = {"s": (0.33, 0.50, 1024), "x": (1.00, 1.25, 512)}  # YOLOv8 depth, width, max channels


class Conv(nn.Module):
    """Convolution without bias, batch norm, SiLU (ultralytics Conv)."""

    def __init__(self, c1: int, c2: int, k: int = 1, s: int = 1) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c1, c2, k, s, k // 2, bias=False)
        self.bn = nn.BatchNorm2d(c2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.silu(self.bn(self.conv(x)))


class C2f(nn.Module):
    """CSP block with two convolutions and n bottlenecks (ultralytics C2f)."""

    def __init__(self, c1: int, c2: int, n: int, shortcut: bool) -> None:
        super().__init__()
        self.c = c2 // 2
        self.shortcut = shortcut
        self.cv1 = Conv(c1, 2 * self.c)
        self.cv2 = Conv((2 + n) * self.c, c2)
        self.m = nn.ModuleList(nn.Sequential(Conv(self.c, self.c, 3), Conv(self.c, self.c, 3)) for _ in range(n))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = list(self.cv1(x).chunk(2, 1))
        for m in self.m:
            y.append(y[-1] + m(y[-1]) if self.shortcut else m(y[-1]))
        return self.cv2(torch.cat(y, 1))


class SPPF(nn.Module):
    """Spatial pyramid pooling, fast (three chained 5x5 max pools)."""

    def __init__(self, c1: int, c2: int) -> None:
        super().__init__()
        self.cv1 = Conv(c1, c1 // 2)
        self.cv2 = Conv(c1 // 2 * 4, c2)
        self.pool = nn.MaxPool2d(5, 1, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = [self.cv1(x)]
        for _ in range(3):
            y.append(self.pool(y[-1]))
        return self.cv2(torch.cat(y, 1))


def head(c1: int, c_: int, c_out: int) -> nn.Sequential:
    """Two 3x3 Conv and a 1x1 prediction convolution (a Detect / Segment branch)."""
    return nn.Sequential(Conv(c1, c_, 3), Conv(c_, c_, 3), nn.Conv2d(c_, c_out, 1))


class YOLOv8Seg(nn.Module):
    """YOLOv8-seg (FastSAM's network) with nc = 1: outputs [1, 4 + 1 + 32, A] and [1, 32, H/4, W/4] as exported."""

    def __init__(self, size: str = "s", nc: int = 1, nm: int = 32, reg_max: int = 16) -> None:
        super().__init__()
        depth, width, max_ch = SIZES[size]
        c = {k: int(math.ceil(min(k, max_ch) * width / 8) * 8) for k in (64, 128, 256, 512, 1024)}
        n = {k: max(round(k * depth), 1) for k in (3, 6)}
        self.backbone = nn.ModuleList(
            [
                Conv(3, c[64], 3, 2),
                Conv(c[64], c[128], 3, 2),
                C2f(c[128], c[128], n[3], True),
                Conv(c[128], c[256], 3, 2),
                C2f(c[256], c[256], n[6], True),
                Conv(c[256], c[512], 3, 2),
                C2f(c[512], c[512], n[6], True),
                Conv(c[512], c[1024], 3, 2),
                C2f(c[1024], c[1024], n[3], True),
                SPPF(c[1024], c[1024]),
            ]
        )
        self.up4 = C2f(c[1024] + c[512], c[512], n[3], False)
        self.up3 = C2f(c[512] + c[256], c[256], n[3], False)
        self.down3, self.down4 = Conv(c[256], c[256], 3, 2), Conv(c[512], c[512], 3, 2)
        self.pan4 = C2f(c[256] + c[512], c[512], n[3], False)
        self.pan5 = C2f(c[512] + c[1024], c[1024], n[3], False)
        levels = (c[256], c[512], c[1024])
        c2, c3, c4 = max(16, levels[0] // 4, 4 * reg_max), max(levels[0], nc), max(levels[0] // 4, nm)
        self.box = nn.ModuleList(head(ch, c2, 4 * reg_max) for ch in levels)
        self.cls = nn.ModuleList(head(ch, c3, nc) for ch in levels)
        self.coef = nn.ModuleList(head(ch, c4, nm) for ch in levels)
        npr = c[256]
        self.proto = nn.Sequential(
            Conv(levels[0], npr, 3), nn.ConvTranspose2d(npr, npr, 2, 2), Conv(npr, npr, 3), Conv(npr, nm)
        )
        self.register_buffer("bins", torch.arange(reg_max, dtype=torch.float32))
        self.reg_max = reg_max

    def features(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """P3, P4, P5 of the PAN neck (strides 8, 16, 32)."""
        taps = []
        for i, layer in enumerate(self.backbone):
            x = layer(x)
            if i in (4, 6):
                taps.append(x)
        up = nn.functional.interpolate
        p4 = self.up4(torch.cat((up(x, scale_factor=2.0), taps[1]), 1))
        p3 = self.up3(torch.cat((up(p4, scale_factor=2.0), taps[0]), 1))
        n4 = self.pan4(torch.cat((self.down3(p3), p4), 1))
        n5 = self.pan5(torch.cat((self.down4(n4), x), 1))
        return p3, n4, n5

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        levels = self.features(x)
        boxes, scores, coefs = [], [], []
        for level, stride, box, cls, coef in zip(levels, (8, 16, 32), self.box, self.cls, self.coef):
            h, w = level.shape[2:]
            ys, xs = torch.meshgrid(torch.arange(h) + 0.5, torch.arange(w) + 0.5, indexing="ij")
            centre = torch.stack((xs, ys)).reshape(2, -1)
            dist = (box(level).reshape(1, 4, self.reg_max, -1).softmax(2) * self.bins[:, None]).sum(2)
            lt, rb = dist[:, :2], dist[:, 2:]
            boxes.append(torch.cat(((centre + (rb - lt) / 2) * stride, (lt + rb) * stride), 1))
            scores.append(cls(level).flatten(2).sigmoid())
            coefs.append(coef(level).flatten(2))
        return torch.cat((torch.cat(boxes, 2), torch.cat(scores, 2), torch.cat(coefs, 2)), 1), self.proto(levels[0])


def export_fastsam_proxy(path: Path, size: str, imgsz: int) -> int:
    """Write the YOLOv8-seg proxy as ONNX (as ultralytics exports it); returns its parameter count."""
    model = YOLOv8Seg(size).eval()
    with warnings.catch_warnings():  # the TorchScript exporter (the one ultralytics uses) warns it is legacy
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            (torch.zeros(1, 3, imgsz, imgsz),),
            str(path),
            dynamo=False,
            opset_version=17,
            input_names=["images"],
            output_names=["output0", "output1"],
        )
    return sum(p.numel() for p in model.parameters())


def median_s(fn, frames: list[ImageEvidence], warmup: int) -> float:
    """Median wall time of ``fn`` over the frames, after ``warmup`` untimed calls."""
    for frame in frames[:warmup]:
        fn(frame)
    times = []
    for frame in frames:
        start = time.perf_counter()
        fn(frame)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def make_frames(n: int) -> list[ImageEvidence]:
    """Random 640x480 RGB-D frames."""
    rng = np.random.default_rng(0)
    return [
        ImageEvidence(
            rng.integers(0, 256, (480, 640, 3), dtype=np.uint8),
            np.zeros((480, 640), np.float32),
            np.zeros((480, 640), np.float32),
            np.zeros((480, 640), bool),
        )
        for _ in range(n)
    ]


def time_u2net(backend_class, variant: str, folder: Path, device: str, frames, warmup: int) -> float:
    """Median seconds of the saliency backend of ``variant`` with random weights."""
    path = folder / f"{variant}.pth"
    torch.save(build_u2net(variant).state_dict(), path)
    backend = backend_class(BackendConfig(variant, weights=path, device=device))
    return median_s(backend.saliency, frames, warmup)


def time_fastsam(
    folder: Path, size: str, imgsz: int, device: str, frames, warmup: int
) -> tuple[float, float, int, int]:
    """Median seconds of the network alone and of the whole backend, parameter count, masks per frame."""
    path = folder / f"fastsam-{size}-proxy.onnx"
    params = export_fastsam_proxy(path, size, imgsz)
    backend = FastSAMSegmentation(BackendConfig("fastsam", weights=path, device=device))
    session = open_session(path, device)
    blob = np.zeros((1, 3, imgsz, imgsz), np.float32)
    network = median_s(lambda _: session.run(None, {"images": blob}), frames, warmup)
    whole = median_s(backend.segment, frames, warmup)
    return network, whole, params, len(backend.segment(frames[0]))


def row(label: str, seconds: float, paper: tuple[float, float] | None) -> str:
    """One line of the table; the ratio is ours / the paper's median."""
    if paper is None:
        return f"  {label:<44} {seconds:8.3f}"
    return f"  {label:<44} {seconds:8.3f}   {paper[0]:.3f} / {paper[1]:.3f}   {seconds / paper[1]:6.2f}x"


def main() -> None:
    """Parse arguments, time the three backends, print them beside Table I."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--device", default="cpu", help="cpu or cuda (FastSAM on cuda needs onnxruntime-gpu)")
    parser.add_argument("--fastsam-size", choices=sorted(SIZES), default="s")
    parser.add_argument("--imgsz", type=int, default=640, help="FastSAM input side")
    args = parser.parse_args()
    frames = make_frames(args.frames)
    print(
        f"640x480 frames, median of {args.frames}, device {args.device}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} CPU threads"
    )
    print(f"  {'stage':<44} {'ours s':>8}   paper mean / median s   ours/paper")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        try:
            for cls, variant in ((U2NetSaliency, "u2net"), (U2NetPSaliency, "u2netp")):
                seconds = time_u2net(cls, variant, folder, args.device, frames, args.warmup)
                print(row(f"4 saliency, {variant}", seconds, PAPER["u2net"]))
        except BackendUnavailable as exc:
            print(f"  U²-Net unavailable: {exc}")
        try:
            network, whole, params, masks = time_fastsam(
                folder, args.fastsam_size, args.imgsz, args.device, frames, args.warmup
            )
        except BackendUnavailable as exc:
            print(f"  FastSAM unavailable: {exc}")
            return
        label = f"FastSAM-{args.fastsam_size} proxy {params / 1e6:.1f}M {args.imgsz}px"
        print(row(f"5 {label}, network", network, None))
        print(row(f"5 {label}, {masks} masks", whole, PAPER["fastsam"]))


if __name__ == "__main__":
    main()
