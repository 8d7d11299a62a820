"""Unroll as users install it: the sdist and the wheel built from a clean copy of the
checkout, the wheel built again from the sdist, both checked by twine; the wheel installed
(not editable) into a fresh virtual environment and run from a folder outside the checkout:
the editor's smoke test, a new world, a spawn through the shipped restorer, every export,
`unroll models`. Also the wheel imported as a zip.

Slow (about two minutes: each isolated build fetches setuptools from the package index);
`pytest -m "not slow"` leaves it out, CI runs it. The environment sees the system's
site-packages so the heavy dependencies are there already: pip installs only the wheel
(checking that every dependency it declares is satisfied), and the tests assert that
`editor` is imported from the environment, not from the checkout.
"""

import hashlib
import os
import re
import shutil
import subprocess
import sys
import tarfile
import venv
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
VERSION = re.search(r'^version = "([^"]+)"', (ROOT / "pyproject.toml").read_text(), re.M)[1]
# The checkout must not leak into the installed program's imports.
ENV = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}


def run(*cmd, cwd, env=None, timeout=600) -> str:
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env or ENV, capture_output=True,
                       text=True, timeout=timeout)
    assert r.returncode == 0, (f"{' '.join(map(str, cmd))}: exit {r.returncode}\n"
                               f"{r.stdout[-4000:]}\n{r.stderr[-4000:]}")
    return r.stdout


def copy_checkout(dest: Path) -> Path:
    """What a clean clone holds: the files git tracks and would add (not build/,
    *.egg-info or caches a previous build left, which setuptools would pick up)."""
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others",
                                 "--exclude-standard"], cwd=ROOT, capture_output=True,
                                check=True).stdout.decode().split("\0")
    except (OSError, subprocess.CalledProcessError):  # not a git checkout: all but the usual
        shutil.copytree(ROOT, dest, ignore=shutil.ignore_patterns(
            ".git", "build", "dist", "*.egg-info", "__pycache__", ".*cache", ".hypothesis"))
        return dest
    for name in filter(None, listed):
        if (ROOT / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dest / name)
    return dest


def contents(wheel: Path) -> dict[str, str]:
    """Each member's SHA-256 (RECORD, which lists them, left out)."""
    with zipfile.ZipFile(wheel) as z:
        return {n: hashlib.sha256(z.read(n)).hexdigest() for n in z.namelist()
                if not n.endswith("/RECORD")}


@pytest.fixture(scope="module")
def dists(tmp_path_factory):
    work = tmp_path_factory.mktemp("dists")
    source = copy_checkout(work / "checkout")
    run(sys.executable, "-m", "build", "--sdist", "--wheel", "--outdir", work / "dist", source,
        cwd=work)
    (sdist,) = (work / "dist").glob("unroll-*.tar.gz")
    (wheel,) = (work / "dist").glob("unroll-*.whl")
    safe = {"filter": "data"} if hasattr(tarfile, "data_filter") else {}  # 3.12 warns without
    with tarfile.open(sdist) as tar:
        tar.extractall(work / "unpacked", **safe)
    (unpacked,) = (work / "unpacked").iterdir()
    run(sys.executable, "-m", "build", "--wheel", "--outdir", work / "from-sdist", unpacked,
        cwd=work)
    (rebuilt,) = (work / "from-sdist").glob("unroll-*.whl")
    return {"source": source, "sdist": sdist, "wheel": wheel, "rebuilt": rebuilt}


def test_the_wheel_holds_the_whole_program(dists):
    source, names = dists["source"], set(contents(dists["wheel"]))
    modules = {p.relative_to(source).as_posix() for p in (source / "editor").rglob("*.py")}
    assert modules - names == set(), "modules left out of the wheel"
    shipped = {f"editor/resources/{p.relative_to(source / 'resources').as_posix()}"
               for p in (source / "resources").rglob("*")
               if p.is_file() and "__pycache__" not in p.parts}
    assert shipped - names == set(), "resources left out of the wheel"
    assert "editor/py.typed" in names
    licences = {n.split(".dist-info/licenses/")[1] for n in names if "/licenses/" in n}
    assert licences == {"LICENSE", "resources/vendor/pannellum/LICENSE",
                        "resources/vendor/marzipano/LICENSE.txt"}
    assert not [n for n in names if ".data/" in n], "data files outside the package"
    assert dists["wheel"].name == f"unroll-{VERSION}-py3-none-any.whl"


def test_the_sdist_builds_the_same_wheel(dists):
    assert contents(dists["rebuilt"]) == contents(dists["wheel"])
    with tarfile.open(dists["sdist"]) as tar:
        names = {n.split("/", 1)[1] for n in tar.getnames() if "/" in n}
    assert {"CHANGELOG.md", "LICENSE", "setup.py", "tests/conftest.py"} <= names


def test_twine_check(dists):
    out = run(sys.executable, "-m", "twine", "check", "--strict", dists["sdist"],
              dists["wheel"], dists["rebuilt"], cwd=dists["sdist"].parent)
    assert out.count("PASSED") == 3, out


@pytest.fixture(scope="module")
def installed(dists, tmp_path_factory):
    """A fresh environment with the wheel installed, and a folder outside the checkout."""
    env = tmp_path_factory.mktemp("venv")
    venv.create(env, system_site_packages=True, with_pip=False)
    python = env / ("Scripts" if os.name == "nt" else "bin") / "python"
    run(sys.executable, "-m", "pip", "--python", python, "install", "--quiet",
        dists["wheel"], cwd=env)
    purelib = Path(run(python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))",
                       cwd=env).strip()).resolve()
    here = tmp_path_factory.mktemp("elsewhere")
    assert not here.resolve().is_relative_to(ROOT)
    return {"python": python, "unroll": python.parent / "unroll", "purelib": purelib,
            "here": here}


def test_the_installed_wheel_is_what_runs(installed):
    where = run(installed["python"], "-c", "import editor, editor.base.paths as p; "
                "print(editor.__file__); print(p.resource('restorer.onnx'))",
                cwd=installed["here"]).split()
    for path in where:
        assert Path(path).resolve().is_relative_to(installed["purelib"]), where
    assert run(installed["unroll"], "--version", cwd=installed["here"]).strip() == \
        f"unroll {VERSION}"


def test_the_installed_editor_and_commands(installed):
    unroll, here = installed["unroll"], installed["here"]
    run(unroll, "--smoke-test", "smoke.png", cwd=here)  # exit 0 only if every step worked
    assert (here / "smoke.png").stat().st_size > 0
    run(unroll, "new", "w.world", "--demo", "--width", 512, cwd=here)
    assert run(unroll, "spawn", "w.world", "--from", "s1", "--yaw", 0, "--step", 0.3,
               "--backend", "learned", cwd=here).strip() == "s2"
    assert "verified" in run(unroll, "models", cwd=here)


@pytest.mark.parametrize("fmt,out,shipped", [
    ("web", "web", {"unroll-viewer.js": "web/unroll-viewer.js"}),
    ("web", "web.zip", {"unroll-geometry.js": "web/unroll-geometry.js"}),
    ("pannellum", "pannellum", {"pannellum/pannellum.js": "vendor/pannellum/pannellum.js",
                                "pannellum/LICENSE": "vendor/pannellum/LICENSE"}),
    ("marzipano", "marzipano", {"vendor/marzipano.js": "vendor/marzipano/marzipano.js",
                                "vendor/LICENSE.txt": "vendor/marzipano/LICENSE.txt"}),
    ("glb", "w.glb", {}),
    ("ply", "w.ply", {}),
])
def test_the_installed_exports(installed, fmt, out, shipped):
    here = installed["here"]
    if not (here / "w.world").exists():  # run alone, without the test above
        run(installed["unroll"], "new", "w.world", "--demo", "--width", 512, cwd=here)
    zipped = ["--zip"] if out.endswith(".zip") else []
    run(installed["unroll"], "export", "w.world", f"out-{out}", "--format", fmt, *zipped,
        cwd=here)
    target = here / f"out-{out}"
    if fmt == "glb":
        assert target.read_bytes()[:4] == b"glTF"
    elif fmt == "ply":
        assert target.read_bytes()[:3] == b"ply"
    for name, resource in shipped.items():
        if zipped:
            with zipfile.ZipFile(target) as z:
                got = z.read(name)
        else:
            got = (target / name).read_bytes()
        assert got == (ROOT / "resources" / resource).read_bytes(), name


def test_a_target_install_finds_its_resources(dists, tmp_path):
    """`pip install --target` (no sys.prefix/share there, where data-files used to go)."""
    target = tmp_path / "target"
    run(sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", target,
        dists["wheel"], cwd=tmp_path)
    env = dict(ENV, PYTHONPATH=str(target))
    model = run(sys.executable, "-c", "from editor.restore_onnx import SHIPPED_MODEL as m; "
                "print(m)", cwd=tmp_path, env=env).strip()
    assert Path(model).resolve().is_relative_to(target.resolve()), model
    assert "verified" in run(sys.executable, "-m", "editor", "models", cwd=tmp_path, env=env)


def test_the_wheel_as_a_zip_import(dists, tmp_path):
    """Imported from the wheel file itself: the resources are copied out once, the model
    beside its metadata, and removed when the process ends."""
    out = run(sys.executable, "-c", f"""
import hashlib, sys
sys.path.insert(0, {str(dists['wheel'])!r})
import editor, editor.base.paths as paths
from editor import restore_onnx
assert editor.__file__.startswith({str(dists['wheel'])!r}), editor.__file__
model = restore_onnx.load_model(None)
print(restore_onnx.verify_checksum(model.path)["sha256"])
print(hashlib.sha256(paths.resource("web/unroll-viewer.js").read_bytes()).hexdigest())
print(model.path.parent)
""", cwd=tmp_path).split()
    assert out[0] == sha256(ROOT / "resources/restorer.onnx")
    assert out[1] == sha256(ROOT / "resources/web/unroll-viewer.js")
    assert not Path(out[2]).exists(), "the copied resources were left behind"


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()
