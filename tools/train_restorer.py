"""Train the learned restorer shipped in resources/ and export it to ONNX.

    pip install -e '.[train]'          # PyTorch CPU: torch==2.13.0 (the wheel on this machine)
    python tools/train_restorer.py --data ../shared/data/panoramas --minutes 20

Pairs come from `tools/pairs.py`: sphere pairs (`sphere_pair`) from real panoramas
(all but the held-out ones) and procedural demo-world renders used as sphere
textures — the input is the warp of what the old viewpoint saw plus the stretch
map, the target is the supersampled true view, no holes — and, for the v2
contract, depth-warp pairs (`depth_pair`) in demo worlds of several seeds, whose
disocclusion holes come inpainted as the editor's depth spawn leaves them, with
the hole mask as a fifth input channel. The network is a small U-Net working at
half resolution (pixel-unshuffle in, pixel-shuffle out) that predicts a
residual; the editor composites it only where the stretch map says detail was
lost and in the holes. `--init` starts from an exported model's weights (a v1
file too: the mask's weights start at zero). Writes resources/restorer.onnx and resources/restorer.onnx.json (SHA-256,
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

from editor.world import images  # noqa: E402
from editor.geometry import synth  # noqa: E402
import pairs  # noqa: E402  (tools/pairs.py, beside this script)
from editor.restore_onnx import (LEARNED_CONTRACT, LEARNED_CONTRACT_V1,  # noqa: E402
                                 composite_weight, encode_input)

HELD_OUT = ("crystals2_cell_49.jpg", "crystals2_cell_55.jpg")  # never trained on
HELD_OUT_DEMO_SEED = 7
DEPTH_SEEDS = (0, 1, 2, 3, 4, 5, 6, 8)  # demo worlds for the depth-warp pairs (not 7)
CONTRACTS = {"v1": (LEARNED_CONTRACT_V1, 4), "v2": (LEARNED_CONTRACT, 5)}


def build_model(channels=(16, 32, 48), inputs=5):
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
            self.enc0 = block(4 * inputs, c0)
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


def make_depth_pairs(seeds, width, moves, rng):
    return [pairs.depth_pair(seed, float(rng.uniform(0, 360)), float(rng.uniform(0.3, 0.6)),
                             width) for seed in seeds for _ in range(moves)]


def init_from(model, path: Path):
    """Copy an exported model's weights in (zero-padding the first conv's new inputs)."""
    import onnx
    import torch
    from onnx import numpy_helper
    state = model.state_dict()
    for t in onnx.load(str(path)).graph.initializer:
        if t.name in state:
            w = torch.from_numpy(numpy_helper.to_array(t).copy())
            pad = state[t.name].shape[1] - w.shape[1] if w.ndim == 4 else 0
            state[t.name] = torch.cat([w, w.new_zeros(w.shape[0], pad, *w.shape[2:])], 1) \
                if pad > 0 else w
    model.load_state_dict(state)


def sample_batch(data, batch, size, rng, channels=5):
    xs, ys, ws = [], [], []
    while len(xs) < batch:
        p = data[rng.integers(len(data))]
        h, w = p.stretch.shape
        if p.holes is not None and p.holes.any() and rng.random() < 0.6:  # on a hole
            hy, hx = np.argwhere(p.holes)[rng.integers(p.holes.sum())]
            y = int(np.clip(hy - rng.integers(size), 0, h - size))
            x = int(np.clip(hx - rng.integers(size), 0, w - size))
        else:
            y, x = rng.integers(0, h - size), rng.integers(0, w - size)
        s = p.stretch[y:y + size, x:x + size]
        m = None if p.holes is None else p.holes[y:y + size, x:x + size]
        if (s < 0.9).mean() < 0.3 and rng.random() < 0.8:
            continue  # mostly where something was lost
        xs.append(encode_input(p.distorted[y:y + size, x:x + size], s, m, channels))
        ys.append(p.truth[y:y + size, x:x + size].astype(np.float32).transpose(2, 0, 1) / 255)
        ws.append(composite_weight(s, m if channels == 5 else None)[None])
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
    ap.add_argument("--contract", choices=sorted(CONTRACTS), default="v2",
                    help="v2: the hole mask as a fifth input, trained on depth-warp pairs too")
    ap.add_argument("--depth-seeds", type=int, nargs="*", default=list(DEPTH_SEEDS),
                    help="demo-world seeds for the depth-warp pairs (v2)")
    ap.add_argument("--init", type=Path, help="start from this exported model's weights")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--loss", choices=("mse", "log"), default="mse")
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
    contract, inputs = CONTRACTS[args.contract]
    seeds = [s for s in args.depth_seeds if s != HELD_OUT_DEMO_SEED] if inputs == 5 else []
    data += make_depth_pairs(seeds, args.width, args.moves, rng)
    print(f"{len(data)} pairs ({len(seeds) * args.moves} depth-warp)", flush=True)
    model = build_model(tuple(args.channels), inputs)
    if args.init:
        init_from(model, args.init)
    lr = args.lr
    opt = torch.optim.Adam(model.parameters(), lr=lr / 300)
    deadline = time.monotonic() + args.minutes * 60
    it, losses, baseline = 0, [], []
    t0 = time.monotonic()
    while time.monotonic() < deadline:
        x, y, w = (torch.from_numpy(a) for a in sample_batch(data, args.batch, args.patch, rng,
                                                                  inputs))
        pred = model(x)
        out = x[:, :3] + w * (pred - x[:, :3])   # the editor's composite
        err = ((out - y) ** 2).mean((1, 2, 3))   # MSE: what PSNR measures (L1 barely moved)
        # --loss log: the mean log of each patch's MSE, i.e. every patch's dB count the same
        # (plain MSE lets the holes' large errors drown the stretched regions).
        loss = (err + 1e-6).log().mean() if args.loss == "log" else err.mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(err.mean().item())
        baseline.append(((x[:, :3] - y) ** 2).mean().item())
        it += 1
        frac = (time.monotonic() - t0) / (args.minutes * 60)
        for g in opt.param_groups:   # warm up over 300 iterations, cosine decay over the time
            g["lr"] = lr * min(1.0, it / 300) * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0)))
        if it % 100 == 0:
            print(f"iter {it}  mse {np.mean(losses[-100:]):.6f}  "
                  f"(no restoration {np.mean(baseline[-100:]):.6f})", flush=True)
    model.eval()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, inputs, 64, 128)
    torch.onnx.export(model, (dummy,), str(args.out), input_names=["image"],
                      output_names=["restored"], opset_version=17, dynamo=False,
                      dynamic_axes={"image": {2: "height", 3: "width"},
                                    "restored": {2: "height", 3: "width"}})
    digest = hashlib.sha256(args.out.read_bytes()).hexdigest()
    meta = {"contract": contract, "sha256": digest,
            "inputs": {"image": f"[1,{inputs},H,W] float32: B,G,R in 0..1, clip(log2 stretch,"
                                "-4,4)/4" + (", hole mask (1 in holes)" if inputs == 5 else "")},
            "outputs": {"restored": "[1,3,H,W] float32 B,G,R in 0..1"},
            "multiple": 8,
            "training": {"iterations": it, "minutes": args.minutes, "width": args.width,
                         "moves_per_texture": args.moves, "batch": args.batch,
                         "patch": args.patch, "seed": args.seed, "channels": args.channels,
                         "textures": [n for n, _ in train_tex],
                         "depth_pairs": {"demo_seeds": seeds, "steps": [0.3, 0.6],
                                         "holes": "TELEA-inpainted, stretch 1/16"},
                         "init": args.init.name if args.init else None, "lr": lr,
                         "loss": args.loss,
                         "held_out": list(HELD_OUT) + [f"demo seed {HELD_OUT_DEMO_SEED}"],
                         "final_loss": float(np.mean(losses[-100:])) if losses else None,
                         "torch": torch.__version__}}
    init_meta = Path(str(args.init) + ".json") if args.init else None
    if init_meta and init_meta.is_file():   # the provenance of the starting point
        meta["training"]["init_training"] = json.loads(init_meta.read_text()).get("training")
    Path(str(args.out) + ".json").write_text(json.dumps(meta, indent=2))
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB), sha256 {digest}")


if __name__ == "__main__":
    main()
