"""The diffusion backend on tiny random SD pipelines built here, in both export dialects."""

import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("onnx")
pytest.importorskip("tokenizers")

from editor.restoration import diffusion  # noqa: E402
from editor.restoration.diffusion import ModelFolderError  # noqa: E402
from editor.restoration.restore import Cancelled, RestoreSettings  # noqa: E402

import tiny_sd  # noqa: E402


@pytest.fixture(scope="module", params=["diffusers", "optimum"])
def pipe_dir(request, tmp_path_factory):
    return tiny_sd.build(tmp_path_factory.mktemp(request.param), request.param)


@pytest.fixture(scope="module")
def pipe(pipe_dir):
    return diffusion.load_pipeline(pipe_dir)


def test_tokenizer_gives_the_known_clip_ids(pipe):
    ids = diffusion.tokenize(pipe.tokenizer, "a photo of an astronaut riding a horse on mars")
    expected = [49406, 320, 1125, 539, 550, 18376, 6765, 320, 4558, 525, 7496, 49407]
    assert ids[:12].tolist() == expected
    assert len(ids) == 77 and (ids[12:] == 49407).all()
    long = diffusion.tokenize(pipe.tokenizer, "word " * 200)
    assert len(long) == 77 and long[0] == 49406 and long[76] == 49407
    # Normalisation: case and runs of white space do not matter.
    assert (diffusion.tokenize(pipe.tokenizer, "A  Photo\n") ==
            diffusion.tokenize(pipe.tokenizer, "a photo")).all()


def test_schedules_follow_the_reference_numbers():
    s = diffusion.NoiseSchedule.from_config(None)
    assert s.alphas_cumprod[0] == pytest.approx(0.99915, abs=1e-5)
    assert s.alphas_cumprod[999] == pytest.approx(0.00466, abs=1e-5)
    ddim = diffusion.DDIM(s, 50)
    assert ddim.timesteps[0] == 981 and ddim.timesteps[-1] == 1
    # img2img strength rule: N = 50, strength 0.8 → 40 steps starting at t = 781.
    run = diffusion.img2img_steps(50, 0.8)
    assert run == 40 and ddim.timesteps[50 - run] == 781
    euler = diffusion.Euler(s, 10)
    assert euler.timesteps[0] == 999 and euler.sigmas[-1] == 0.0
    assert euler.init_noise_sigma == pytest.approx(np.sqrt((1 - s.alphas_cumprod[999])
                                                           / s.alphas_cumprod[999]), rel=1e-6)


def test_ddim_recovers_x0_with_a_perfect_noise_prediction():
    s = diffusion.NoiseSchedule.from_config(None)
    ddim = diffusion.DDIM(s, 10)
    rng = np.random.default_rng(0)
    x0 = rng.standard_normal((1, 4, 4, 4))
    noise = rng.standard_normal(x0.shape)
    x = ddim.add_noise(x0, noise, 0)
    for i in range(10):
        a = s.alphas_cumprod[ddim.timesteps[i]]
        eps = (x - np.sqrt(a) * x0) / np.sqrt(1 - a)
        x = ddim.step(eps, i, x, rng)
    # Deterministic DDIM keeps the same noise: it ends at ᾱ0 (set_alpha_to_one is false).
    a0 = s.alphas_cumprod[0]
    assert np.allclose(x, np.sqrt(a0) * x0 + np.sqrt(1 - a0) * noise, atol=1e-6)
    assert np.abs(x - x0).max() < 0.15


def test_txt2img_is_2_to_1_deterministic_and_seamless(pipe):
    settings = RestoreSettings(prompt="a cave", steps=6, seed=3)
    a = diffusion.txt2img(pipe, settings, 256)
    assert a.shape == (128, 256, 3) and a.dtype == np.uint8
    assert np.array_equal(a, diffusion.txt2img(pipe, settings, 256))
    b = diffusion.txt2img(pipe, RestoreSettings(prompt="a cave", steps=6, seed=4), 256)
    assert not np.array_equal(a, b)
    img = a.astype(float)
    seam = np.abs(img[:, 0] - img[:, -1]).mean()
    inside = np.abs(np.diff(img, axis=1)).mean(axis=(0, 2))
    assert seam <= np.percentile(inside, 95) + 1.0, (seam, inside.mean())


def test_prompt_and_guidance_matter(pipe):
    base = RestoreSettings(prompt="a cave", steps=4, seed=1)
    a = diffusion.txt2img(pipe, base, 128)
    b = diffusion.txt2img(pipe, RestoreSettings(prompt="a beach", steps=4, seed=1), 128)
    assert not np.array_equal(a, b)


def test_img2img_strength(pipe):
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (128, 256, 3), dtype=np.uint8)
    init = diffusion.encode_image(pipe, image, np.random.default_rng(1))
    zero = diffusion.denoise(pipe, RestoreSettings(strength=0.0, steps=10), init.shape, init)
    assert np.array_equal(zero, init)  # strength 0 returns the input's latents
    weak = diffusion.img2img(pipe, image, RestoreSettings(prompt="x", strength=0.2, steps=10))
    strong = diffusion.img2img(pipe, image, RestoreSettings(prompt="x", strength=1.0,
                                                               steps=10))
    assert weak.shape == image.shape
    start = diffusion.decode_latents(pipe, init)
    start = np.asarray(__import__("cv2").resize(start, (256, 128)))
    assert np.abs(weak.astype(float) - start).mean() < np.abs(strong.astype(float) - start).mean()


def test_cancel_between_steps(pipe):
    steps = []

    def progress(done, total):
        steps.append(done)

    with pytest.raises(Cancelled):
        diffusion.txt2img(pipe, RestoreSettings(steps=20), 128, progress,
                          cancel=lambda: len(steps) >= 3)
    assert len(steps) == 3


def test_backend_through_restore_interface(pipe_dir):
    from editor.restoration.restore import get_restorer
    image = np.full((128, 256, 3), 90, np.uint8)
    settings = RestoreSettings(backend="diffusion", model=str(pipe_dir), prompt="p",
                               steps=4, strength=0.5, seed=2)
    out = get_restorer("diffusion").restore(image, np.ones((128, 256), np.float32), settings)
    assert out.shape == image.shape
    again = get_restorer("diffusion").restore(image, np.ones((128, 256), np.float32), settings)
    assert np.array_equal(out, again)


def test_incomplete_folder_is_explained(tmp_path, pipe_dir):
    import shutil
    broken = tmp_path / "broken"
    shutil.copytree(pipe_dir, broken)
    shutil.rmtree(broken / "unet")
    (broken / "tokenizer" / "merges.txt").unlink()
    with pytest.raises(ModelFolderError) as err:
        diffusion.load_pipeline(broken)
    assert "unet/model.onnx is missing" in str(err.value)
    assert "merges.txt" in str(err.value)
    (broken / "evil.so").write_bytes(b"\0")
    assert any("custom-op" in p for p in diffusion.validate_folder(broken))


def run_cli(*args):
    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    return subprocess.run([sys.executable, "-m", "editor", *map(str, args)], capture_output=True,
                          text=True, env=env, timeout=300)


def test_cli_txt2img_world_and_img2img_spawn(tmp_path, pipe_dir):
    world = tmp_path / "gen.world"
    r = run_cli("new", world, "--prompt", "a glowing cave", "--model", pipe_dir, "--width", 256,
                "--steps", 4)
    assert r.returncode == 0, r.stderr
    r = run_cli("spawn", world, "--from", "s1", "--yaw", 0, "--step", 0.3, "--backend",
                "diffusion", "--model", pipe_dir, "--steps", 4, "--strength", 0.6)
    assert r.returncode == 0, r.stderr
    import json
    info = json.loads(run_cli("info", world, "--json").stdout)
    s2 = next(s for s in info["scenes"] if s["id"] == "s2")
    assert s2["backend"] == "diffusion" and s2["settings"]["strength"] == 0.6
    assert info["scenes"][0]["width"] == 256 and info["prompt"] == "a glowing cave"
    out = tmp_path / "healed.png"
    src = tmp_path / "src.png"
    assert run_cli("demo", src, "--width", 256).returncode == 0
    r = run_cli("restore", src, out, "--backend", "diffusion", "--model", pipe_dir,
                "--steps", 3, "--seed", 5)
    assert r.returncode == 0, r.stderr and out.exists()
    r = run_cli("restore", src, out, "--backend", "diffusion", "--model", tmp_path)
    assert r.returncode == 1 and "unet/model.onnx is missing" in r.stderr


def test_masked_img2img_is_full_strength_in_holes_only(pipe):
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (128, 256, 3), dtype=np.uint8)
    init = diffusion.encode_image(pipe, image, np.random.default_rng(1))
    holes = np.zeros(init.shape[2:], bool)
    holes[4:12, 8:20] = True                        # in latent cells
    settings = RestoreSettings(prompt="x", strength=0.1, steps=10, seed=3)
    plain = diffusion.denoise(pipe, settings, init.shape, init)
    masked = diffusion.denoise(pipe, settings, init.shape, init, holes=holes)
    full = diffusion.denoise(pipe, RestoreSettings(prompt="x", strength=1.0, steps=10, seed=3),
                             init.shape, init)
    inside = np.abs(masked - init)[:, :, holes].mean()
    outside = np.abs(masked - init)[:, :, ~holes].mean()
    assert inside > 3 * outside                     # the holes were regenerated
    assert outside < 2 * np.abs(plain - init).mean() + 1e-6  # the rest kept at strength 0.1
    assert inside > 0.5 * np.abs(full - init).mean()  # about as much as full strength


# -- an SD inpainting export (9-channel UNet) ------------------------------------------------
@pytest.fixture(scope="module", params=["diffusers", "optimum"])
def inpaint_dir(request, tmp_path_factory):
    return tiny_sd.build(tmp_path_factory.mktemp(f"inpaint-{request.param}"), request.param,
                         unet_channels=9)


class RecordingSession:
    """An onnxruntime session that keeps every `sample` the UNet is fed."""

    def __init__(self, session):
        self.session, self.samples = session, []

    def __getattr__(self, name):
        return getattr(self.session, name)

    def run(self, outputs, feeds, *args):
        self.samples.append(feeds["sample"].copy())
        return self.session.run(outputs, feeds, *args)


def recording(pipe):
    from dataclasses import replace
    spy = RecordingSession(pipe.unet.session)
    return replace(pipe, unet=replace(pipe.unet, session=spy)), spy


def test_an_inpainting_folder_loads_and_says_so(inpaint_dir):
    assert diffusion.validate_folder(inpaint_dir) == []
    pipe = diffusion.load_pipeline(inpaint_dir)
    assert pipe.inpainting and pipe.unet_channels == 9
    assert "inpainting, 9-channel UNet" in pipe.describe()
    assert not diffusion.load_pipeline(tiny_sd.build(inpaint_dir.parent / "plain")).inpainting


def test_the_inpainting_unet_gets_the_mask_and_the_masked_image(inpaint_dir):
    pipe, spy = recording(diffusion.load_pipeline(inpaint_dir))
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (128, 256, 3), dtype=np.uint8)
    holes = np.zeros((128, 256), bool)
    holes[40:60, 100:140] = True
    stretch = np.ones((128, 256), np.float32)
    stretch[:, :24] = 0.25                       # 4× magnified: repainted too
    settings = RestoreSettings(prompt="x", strength=0.3, steps=5, seed=1,
                               extra={"roll": False})
    out = diffusion.img2img(pipe, image, settings, holes=holes, stretch=stretch)
    assert out.shape == image.shape and len(spy.samples) == 5
    repaint = holes | (stretch <= 0.25)
    mask = diffusion.shrink_mask(repaint, (16, 32))
    masked = np.where(repaint[:, :, None], 127.5, image.astype(np.float32)).astype(np.float32)
    want = diffusion._encode(pipe, masked[:, :, ::-1] / 127.5 - 1.0, np.random.default_rng(9))
    for sample in spy.samples:
        assert sample.shape == (2, 9, 16, 32)     # both guidance halves, 4 + 1 + 4 channels
        assert np.array_equal(sample[0, 4:], sample[1, 4:])
        assert np.array_equal(sample[0, 4] == 1, mask) and set(np.unique(sample[0, 4])) <= {0, 1}
        # the masked image's latents (the optimum dialect samples its posterior: σ ≈ 0.003)
        assert np.abs(sample[0, 5:] - want[0]).max() < 0.03


def test_the_conditioning_rolls_with_the_latents(inpaint_dir):
    """Seamless 360°: the latents move by a random shift after every step; the mask and the
    masked image must move with them."""
    pipe, spy = recording(diffusion.load_pipeline(inpaint_dir))
    image = np.full((128, 256, 3), 120, np.uint8)
    holes = np.zeros((128, 256), bool)
    holes[40:60, 10:60] = True
    diffusion.img2img(pipe, image, RestoreSettings(prompt="x", strength=0.5, steps=6, seed=2),
                      holes=holes)
    first = spy.samples[0][0, 4]
    shifts = []
    for sample in spy.samples:
        found = [s for s in range(32) if np.array_equal(np.roll(first, s, axis=1), sample[0, 4])]
        assert found, "the mask channel is not the hole mask rolled"
        shifts.append(found[0])
        assert np.allclose(np.roll(spy.samples[0][0, 5:], found[0], axis=2), sample[0, 5:])
    assert len(set(shifts)) > 1                  # it did roll


def test_inpainting_keeps_what_is_far_from_holes_at_strength_zero(inpaint_dir):
    """As with the plain UNet: at strength 0 every latent outside the holes ends as the
    input's, so the decoded pixels away from them match the unmasked strength-0 result."""
    pipe = diffusion.load_pipeline(inpaint_dir)
    rng = np.random.default_rng(4)
    image = rng.integers(0, 255, (128, 256, 3), dtype=np.uint8)
    holes = np.zeros((128, 256), bool)
    holes[48:72, 96:136] = True
    settings = RestoreSettings(prompt="x", strength=0.0, steps=6, seed=5)
    kept = diffusion.img2img(pipe, image, settings)
    filled = diffusion.img2img(pipe, image, settings, holes=holes,
                               stretch=np.ones((128, 256), np.float32))
    import cv2
    far = cv2.dilate(holes.astype(np.uint8), np.ones((33, 33), np.uint8)) == 0
    assert np.array_equal(filled[far], kept[far])
    assert np.abs(filled[holes].astype(float) - kept[holes]).mean() > 5  # the holes changed


def test_inpainting_backend_restores_and_records_its_unet(inpaint_dir):
    from editor.restoration.restore import get_restorer, lineage_settings
    image = np.full((128, 256, 3), 90, np.uint8)
    holes = np.zeros((128, 256), bool)
    holes[30:50, 30:80] = True
    settings = RestoreSettings(backend="diffusion", model=str(inpaint_dir), prompt="p",
                               steps=3, strength=0.4, seed=2)
    stretch = np.where(holes, 1 / 16, 1.0).astype(np.float32)
    out = get_restorer("diffusion").restore(image, stretch, settings, holes=holes)
    assert out.shape == image.shape
    assert np.array_equal(out, get_restorer("diffusion").restore(image, stretch, settings,
                                                                 holes=holes))
    assert lineage_settings("diffusion", settings)["unet"] == "inpainting (9 channels)"
    from editor.ops import spawn, worlds
    world = worlds.world_from_panorama(np.full((128, 256, 3), 90, np.uint8))
    result = spawn.spawn_scene(world.scene("s1").panorama.get(),
                               spawn.SpawnRequest("s1", 0.0, 0.3, settings=settings))
    scene = spawn.apply_spawn(world, result)
    assert scene.lineage.settings["unet"] == "inpainting (9 channels)"
    assert scene.lineage.settings["strength"] == 0.4
    plain = RestoreSettings(backend="diffusion", model=str(inpaint_dir.parent / "plain"))
    assert "unet" not in lineage_settings("diffusion", plain)
    # txt2img on an inpainting UNet: everything masked
    assert diffusion.txt2img(diffusion.load_pipeline(inpaint_dir), settings, 128).shape == \
        (64, 128, 3)


def test_a_unet_of_another_channel_count_is_one_clear_line(tmp_path, inpaint_dir):
    import shutil
    odd = tiny_sd.build(tmp_path / "odd", unet_channels=7)
    problems = diffusion.validate_folder(odd)
    assert problems == ["unet/model.onnx: its sample input has 7 channels; expected 4 "
                        "(Stable Diffusion) or 9 (an inpainting export)"]
    with pytest.raises(ModelFolderError) as err:
        diffusion.load_pipeline(odd)
    assert "7 channels" in str(err.value) and "\n" not in str(err.value)
    no_encoder = tmp_path / "no-encoder"
    shutil.copytree(inpaint_dir, no_encoder)
    shutil.rmtree(no_encoder / "vae_encoder")
    assert any("inpainting UNet needs vae_encoder" in p
               for p in diffusion.validate_folder(no_encoder))
