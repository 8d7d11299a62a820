"""Train the learned restorer shipped in resources/ and export it to ONNX.

    pip install -e '.[train]'          # PyTorch CPU: torch==2.13.0 (the wheel on this machine)
    python tools/train_restorer.py --data ../shared/data/panoramas --minutes 12

Pairs come from `tools/pairs.py` (`sphere_pair`): real panoramas (all but the
held-out ones) and procedural demo-world renders used as sphere textures; the
input is the warp of what the old viewpoint saw plus the stretch map, the
target is the supersampled true view. The network is a small U-Net working at
half resolution (pixel-unshuffle in, pixel-shuffle out) that predicts a
residual; the editor composites it only where the stretch map says detail was
lost. Writes resources/restorer.onnx and resources/restorer.onnx.json (SHA-256,
contract, training settings).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from editor import images, synth  # noqa: E402
import pairs  # noqa: E402  (tools/pairs.py, beside this script)
from editor.restore_onnx import (LEARNED_CONTRACT, encode_input,  # noqa: E402
                                 composite_weight)

HELD_OUT = ("crystals2_cell_49.jpg", "crystals2_cell_55.jpg")  # never trained on
HELD_OUT_DEMO_SEED = 7


def build_model(channels=(16, 32, 48)):
    import torch
    from torch import nn

    c0, c1, c2 = channels

    def block(cin, cout, stride=1):
        return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1), nn.LeakyReLU(0.1, inplace=True),
                             nn.Conv2d(cout, cout, 3, 1, 1), nn.LeakyReLU(0.1, inplace=True))

    class Restorer(nn.Module):
        def __init__(self):
            super().__init__()
            self.down = nn.PixelUnshuffle(2)
            self.enc0 = block(16, c0)
            self.enc1 = block(c0, c1, 2)
            self.enc2 = block(c1, c2, 2)
            self.up2 = nn.Sequential(nn.Upsample(scale_factor=2, mode="bilinear",
                                                 align_corners=False),
                                     nn.Conv2d(c2, c1, 3, 1, 1), nn.LeakyReLU(0.1, inplace=True))
            self.dec1 = nn.Sequential(nn.Conv2d(2 * c1, c1, 3, 1, 1), nn.LeakyReLU(0.1, inplace=True))
            self.up1 = nn.Sequential(nn.Upsample(scale_factor=2, mode="bilinear",
                                                 align_corners=False),
                                     nn.Conv2d(c1, c0, 3, 1, 1), nn.LeakyReLU(0.1, inplace=True))
            self.dec0 = nn.Sequential(nn.Conv2d(2 * c0, c0, 3, 1, 1), nn.LeakyReLU(0.1, inplace=True))
            self.out = nn.Conv2d(c0, 12, 3, 1, 1)
            self.shuffle = nn.PixelShuffle(2)
            nn.init.normal_(self.out.weight, std=1e-3)  # start near the identity
            nn.init.zeros_(self.out.bias)

        def forward(self, x):
            e0 = self.enc0(self.down(x))
            e1 = self.enc1(e0)
            e2 = self.enc2(e1)
            d1 = self.dec1(torch.cat([self.up2(e2), e1], 1))
            d0 = self.dec0(torch.cat([self.up1(d1), e0], 1))
            return (x[:, :3] + self.shuffle(self.out(d0))).clamp(0.0, 1.0)

    return Restorer()


def textures(data: Path | None, held_out: bool):
    out = []
    if data is not None:
        for f in sorted(data.glob("*.jpg")):
            if (f.name in HELD_OUT) == held_out:
                out.append((f.name, images.load_panorama(f)))
    seeds = [HELD_OUT_DEMO_SEED] if held_out else [0, 1, 2, 3]
    for seed in seeds:
        out.append((f"demo seed {seed}", synth.render_demo(0, 0, 2048, seed=seed).image))
    return out


def make_pairs(texs, width, moves, rng):
    result = []
    for name, tex in texs:
        for _ in range(moves):
            yaw = float(rng.uniform(0, 360))
            step = float(rng.uniform(0.2, 0.7))
            result.append(pairs.sphere_pair(tex, yaw, step, width))
    return result


def sample_batch(data, batch, size, rng):
    xs, ys, ws = [], [], []
    while len(xs) < batch:
        p = data[rng.integers(len(data))]
        h, w = p.stretch.shape
        y, x = rng.integers(0, h - size), rng.integers(0, w - size)
        s = p.stretch[y:y + size, x:x + size]
        if (s < 0.9).mean() < 0.3 and rng.random() < 0.8:
            continue  # mostly where something was lost
        xs.append(encode_input(p.distorted[y:y + size, x:x + size], s))
        ys.append(p.truth[y:y + size, x:x + size].astype(np.float32).transpose(2, 0, 1) / 255)
        ws.append(composite_weight(s)[None])
    return np.stack(xs), np.stack(ys), np.stack(ws)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "panoramas")
    ap.add_argument("--minutes", type=float, default=12.0)
    ap.add_argument("--width", type=int, default=1024)
    ap.add_argument("--moves", type=int, default=6, help="moves per texture")
    ap.add_argument("--batch", type=int, default=12)
    ap.add_argument("--patch", type=int, default=96)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--channels", type=int, nargs=3, default=[24, 48, 96],
                    help="U-Net widths at 1/2, 1/4 and 1/8 resolution")
    ap.add_argument("--out", type=Path, default=ROOT / "resources" / "restorer.onnx")
    args = ap.parse_args()

    import torch
    torch.manual_seed(args.seed)
    torch.set_num_threads(2)
    rng = np.random.default_rng(args.seed)
    data_dir = args.data if args.data.is_dir() else None
    train_tex = textures(data_dir, held_out=False)
    print(f"{len(train_tex)} training textures; making pairs…", flush=True)
    data = make_pairs(train_tex, args.width, args.moves, rng)
    model = build_model(tuple(args.channels))
    lr = 1e-3
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    deadline = time.monotonic() + args.minutes * 60
    it, losses, baseline = 0, [], []
    t0 = time.monotonic()
    while time.monotonic() < deadline:
        x, y, w = (torch.from_numpy(a) for a in sample_batch(data, args.batch, args.patch, rng))
        pred = model(x)
        out = x[:, :3] + w * (pred - x[:, :3])   # the editor's composite
        loss = ((out - y) ** 2).mean()   # MSE: what PSNR measures (L1 barely moved)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
        baseline.append(((x[:, :3] - y) ** 2).mean().item())
        it += 1
        if it % 100 == 0:
            frac = (time.monotonic() - t0) / (args.minutes * 60)
            for g in opt.param_groups:   # cosine decay over the time budget
                g["lr"] = lr * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0)))
            print(f"iter {it}  mse {np.mean(losses[-100:]):.6f}  "
                  f"(no restoration {np.mean(baseline[-100:]):.6f})", flush=True)
    model.eval()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, 4, 64, 128)
    torch.onnx.export(model, (dummy,), str(args.out), input_names=["image"],
                      output_names=["restored"], opset_version=17, dynamo=False,
                      dynamic_axes={"image": {2: "height", 3: "width"},
                                    "restored": {2: "height", 3: "width"}})
    digest = hashlib.sha256(args.out.read_bytes()).hexdigest()
    meta = {"contract": LEARNED_CONTRACT, "sha256": digest,
            "inputs": {"image": "[1,4,H,W] float32: B,G,R in 0..1, clip(log2 stretch,-4,4)/4"},
            "outputs": {"restored": "[1,3,H,W] float32 B,G,R in 0..1"},
            "multiple": 8,
            "training": {"iterations": it, "minutes": args.minutes, "width": args.width,
                         "moves_per_texture": args.moves, "batch": args.batch,
                         "patch": args.patch, "seed": args.seed, "channels": args.channels,
                         "textures": [n for n, _ in train_tex],
                         "held_out": list(HELD_OUT) + [f"demo seed {HELD_OUT_DEMO_SEED}"],
                         "final_loss": float(np.mean(losses[-100:])) if losses else None,
                         "torch": torch.__version__}}
    Path(str(args.out) + ".json").write_text(json.dumps(meta, indent=2))
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB), sha256 {digest}")


if __name__ == "__main__":
    main()
