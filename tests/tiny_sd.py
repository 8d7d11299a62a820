"""Tiny random Stable Diffusion ONNX pipelines, built in the test, in both export dialects.

Dialect "diffusers": int32 input_ids, int64 [1] timestep, vae_encoder → latent_sample.
Dialect "optimum":   int64 input_ids, float32 rank-0 timestep, vae_encoder → latent_parameters.
`unet_channels=9` makes an inpainting export (sample = latents, mask, masked-image latents).
"""

import gzip
import json
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent / "data"
PNDM_CONFIG = {"_class_name": "PNDMScheduler", "beta_start": 0.00085, "beta_end": 0.012,
               "beta_schedule": "scaled_linear", "num_train_timesteps": 1000, "steps_offset": 1,
               "set_alpha_to_one": False, "skip_prk_steps": True, "clip_sample": False}


def bytes_to_unicode():
    bs = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1)) + \
        list(range(ord("®"), ord("ÿ") + 1))
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return dict(zip(bs, map(chr, cs)))


def write_clip_tokenizer(folder: Path) -> None:
    """vocab.json + merges.txt as in SD's tokenizer/ folder, from CLIP's BPE merges."""
    lines = gzip.decompress((DATA / "clip_bpe_simple_vocab_16e6.txt.gz").read_bytes()) \
        .decode("utf-8").split("\n")
    merges = lines[1:49152 - 256 - 2 + 1]
    vocab = list(bytes_to_unicode().values())
    vocab = vocab + [v + "</w>" for v in vocab] + ["".join(m.split()) for m in merges]
    vocab += ["<|startoftext|>", "<|endoftext|>"]
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "vocab.json").write_text(json.dumps({t: i for i, t in enumerate(vocab)}))
    (folder / "merges.txt").write_text("#version: 0.2\n" + "\n".join(merges) + "\n")


def _save(model, path: Path):
    import onnx
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def build(folder: Path, dialect: str = "diffusers", seed: int = 0, dim: int = 8,
          unet_channels: int = 4) -> Path:
    from onnx import TensorProto as T
    from onnx import helper as h
    from onnx import numpy_helper as nh

    rng = np.random.default_rng(seed)
    opset = [h.make_opsetid("", 17)]
    ids_type = T.INT32 if dialect == "diffusers" else T.INT64
    w = lambda name, a: nh.from_array(np.asarray(a, np.float32), name)  # noqa: E731

    # text encoder: (ids mod 97) → embedding
    te = h.make_graph(
        [h.make_node("Cast", ["input_ids"], ["ids64"], to=T.INT64),
         h.make_node("Mod", ["ids64", "m"], ["idm"]),
         h.make_node("Gather", ["emb", "idm"], ["last_hidden_state"]),
         h.make_node("ReduceMean", ["last_hidden_state"], ["pooler_output"], axes=[1],
                     keepdims=0)],
        "text_encoder",
        [h.make_tensor_value_info("input_ids", ids_type, ["batch", 77])],
        [h.make_tensor_value_info("last_hidden_state", T.FLOAT, ["batch", 77, dim]),
         h.make_tensor_value_info("pooler_output", T.FLOAT, ["batch", dim])],
        [w("emb", rng.standard_normal((97, dim))), nh.from_array(np.array(97, np.int64), "m")])
    _save(h.make_model(te, opset_imports=opset), folder / "text_encoder" / "model.onnx")

    # unet: a conv of the sample (every channel of it) plus terms from the prompt and the
    # timestep
    if dialect == "diffusers":
        t_in = h.make_tensor_value_info("timestep", T.INT64, [1])
    else:
        t_in = h.make_tensor_value_info("timestep", T.FLOAT, [])
    un = h.make_graph(
        [h.make_node("Conv", ["sample", "cw", "cb"], ["c"], pads=[1, 1, 1, 1]),
         h.make_node("ReduceMean", ["encoder_hidden_states"], ["e"], axes=[1, 2], keepdims=0),
         h.make_node("Reshape", ["e", "shape4"], ["e4"]),
         h.make_node("Mul", ["e4", "half"], ["e5"]),
         h.make_node("Cast", ["timestep"], ["tf"], to=T.FLOAT),
         h.make_node("Reshape", ["tf", "one4"], ["t4"]),
         h.make_node("Mul", ["t4", "tscale"], ["t5"]),
         h.make_node("Add", ["c", "e5"], ["ce"]),
         h.make_node("Add", ["ce", "t5"], ["out_sample"])],
        "unet",
        [h.make_tensor_value_info("sample", T.FLOAT, ["batch", unet_channels, "h", "w"]), t_in,
         h.make_tensor_value_info("encoder_hidden_states", T.FLOAT, ["batch", 77, dim])],
        [h.make_tensor_value_info("out_sample", T.FLOAT, ["batch", 4, "h", "w"])],
        [w("cw", rng.standard_normal((4, unet_channels, 3, 3)) * 0.08), w("cb", np.zeros(4)),
         nh.from_array(np.array([-1, 1, 1, 1], np.int64), "shape4"),
         nh.from_array(np.array([1, 1, 1, 1], np.int64), "one4"),
         w("half", 0.5), w("tscale", 1e-4)])
    _save(h.make_model(un, opset_imports=opset), folder / "unet" / "model.onnx")

    # vae encoder: 8×8 average pool, 1×1 conv to 4 (sample) or 8 (mean, logvar) channels
    out_name = "latent_sample" if dialect == "diffusers" else "latent_parameters"
    out_ch = 4 if dialect == "diffusers" else 8
    enc = h.make_graph(
        [h.make_node("AveragePool", ["sample"], ["p"], kernel_shape=[8, 8], strides=[8, 8]),
         h.make_node("Conv", ["p", "ew", "eb"], [out_name])],
        "vae_encoder", [h.make_tensor_value_info("sample", T.FLOAT, ["batch", 3, "H", "W"])],
        [h.make_tensor_value_info(out_name, T.FLOAT, ["batch", out_ch, "h", "w"])],
        [w("ew", rng.standard_normal((out_ch, 3, 1, 1)) * 0.5),
         w("eb", np.r_[np.zeros(4), np.full(out_ch - 4, -8.0)] if out_ch == 8 else np.zeros(4))])
    _save(h.make_model(enc, opset_imports=opset), folder / "vae_encoder" / "model.onnx")

    # vae decoder: 1×1 conv to RGB, ×8 linear upsampling, tanh
    dec = h.make_graph(
        [h.make_node("Conv", ["latent_sample", "dw", "db"], ["rgb"]),
         h.make_node("Resize", ["rgb", "", "scales"], ["up"], mode="linear"),
         h.make_node("Tanh", ["up"], ["sample"])],
        "vae_decoder",
        [h.make_tensor_value_info("latent_sample", T.FLOAT, ["batch", 4, "h", "w"])],
        [h.make_tensor_value_info("sample", T.FLOAT, ["batch", 3, "H", "W"])],
        [w("dw", rng.standard_normal((3, 4, 1, 1)) * 0.5), w("db", np.zeros(3)),
         w("scales", [1, 1, 8, 8])])
    _save(h.make_model(dec, opset_imports=opset), folder / "vae_decoder" / "model.onnx")

    write_clip_tokenizer(folder / "tokenizer")
    (folder / "scheduler").mkdir(parents=True, exist_ok=True)
    (folder / "scheduler" / "scheduler_config.json").write_text(json.dumps(PNDM_CONFIG))
    (folder / "model_index.json").write_text(json.dumps({"_class_name":
                                                         "OnnxStableDiffusionPipeline"}))
    return folder
