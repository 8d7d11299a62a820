"""Name the system libraries that Qt's platform plugin cannot load, before Qt aborts.

PySide6's wheels bundle Qt but not the system libraries its platform plugins link
against (the xcb family, libxkbcommon, EGL/GL, fontconfig, GLib, D-Bus). When one is
missing, Qt prints "Could not load the Qt platform plugin" and aborts the process. This
module (pure Python, no Qt import) reads the DT_NEEDED entries of the Qt files the editor
loads (the PySide6 modules and the platform plugin), follows the bundled ones through
their RUNPATH, asks the dynamic loader for each system one (ctypes), and names the
missing ones with the Debian/Ubuntu packages that provide them.
"""

from __future__ import annotations

import ctypes
import importlib.util
import os
import struct
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

# soname -> Debian/Ubuntu package. Same names on Debian 12 and Ubuntu 24.04, except
# where Ubuntu's 64-bit time_t transition renamed the package (the second name).
# Checked in minimal debootstrap chroots of both (dpkg -S on the resolved files).
PACKAGES: dict[str, str | tuple[str, str]] = {
    "libEGL.so.1": "libegl1",
    "libGL.so.1": "libgl1",
    "libOpenGL.so.0": "libopengl0",
    "libX11.so.6": "libx11-6",
    "libX11-xcb.so.1": "libx11-xcb1",
    "libxcb.so.1": "libxcb1",
    "libxcb-cursor.so.0": "libxcb-cursor0",
    "libxcb-icccm.so.4": "libxcb-icccm4",
    "libxcb-image.so.0": "libxcb-image0",
    "libxcb-keysyms.so.1": "libxcb-keysyms1",
    "libxcb-randr.so.0": "libxcb-randr0",
    "libxcb-render.so.0": "libxcb-render0",
    "libxcb-render-util.so.0": "libxcb-render-util0",
    "libxcb-shape.so.0": "libxcb-shape0",
    "libxcb-shm.so.0": "libxcb-shm0",
    "libxcb-sync.so.1": "libxcb-sync1",
    "libxcb-util.so.1": "libxcb-util1",
    "libxcb-xfixes.so.0": "libxcb-xfixes0",
    "libxcb-xkb.so.1": "libxcb-xkb1",
    "libxkbcommon.so.0": "libxkbcommon0",
    "libxkbcommon-x11.so.0": "libxkbcommon-x11-0",
    "libfontconfig.so.1": "libfontconfig1",
    "libfreetype.so.6": "libfreetype6",
    "libglib-2.0.so.0": ("libglib2.0-0", "libglib2.0-0t64"),
    "libgthread-2.0.so.0": ("libglib2.0-0", "libglib2.0-0t64"),
    "libdbus-1.so.3": "libdbus-1-3",
    "libwayland-client.so.0": "libwayland-client0",
    "libwayland-cursor.so.0": "libwayland-cursor0",
    "libwayland-egl.so.1": "libwayland-egl1",
    "libz.so.1": "zlib1g",
    "libzstd.so.1": "libzstd1",
}

Loader = Callable[[str], "str | None"]


def load_error(soname: str) -> str | None:
    """None when the dynamic loader can load `soname`, else the library it could not find.

    The loader's own search applies (LD_LIBRARY_PATH, ld.so.cache, the system
    directories), as it will when Qt loads the plugin. When `soname` is present but one
    of its own dependencies is not, that dependency is the one named.
    """
    try:
        ctypes.CDLL(soname)
    except OSError as exc:
        text = str(exc)
        if ": cannot open shared object file" in text:
            return text.split(": cannot open shared object file")[0].strip()
        return soname
    return None


def elf_dynamic(path: str | os.PathLike) -> tuple[list[str], list[str]]:
    """The DT_NEEDED sonames and the DT_RUNPATH/DT_RPATH directories of an ELF file.

    Directories keep `$ORIGIN` unexpanded. Raises ValueError for a file that is not ELF.
    """
    data = Path(path).read_bytes()
    if data[:4] != b"\x7fELF":
        raise ValueError(f"{path}: not an ELF file")
    wide = data[4] == 2
    end = "<" if data[5] == 1 else ">"
    if wide:
        phoff, = struct.unpack_from(end + "Q", data, 0x20)
        phentsize, phnum = struct.unpack_from(end + "HH", data, 0x36)
    else:
        phoff, = struct.unpack_from(end + "I", data, 0x1C)
        phentsize, phnum = struct.unpack_from(end + "HH", data, 0x2A)
    loads: list[tuple[int, int, int]] = []  # (vaddr, file offset, file size)
    dynamic: tuple[int, int] | None = None
    for i in range(phnum):
        at = phoff + i * phentsize
        if wide:
            p_type, _flags, offset, vaddr, _paddr, filesz = struct.unpack_from(
                end + "IIQQQQ", data, at)
        else:
            p_type, offset, vaddr, _paddr, filesz = struct.unpack_from(end + "IIIII", data, at)
        if p_type == 1:  # PT_LOAD
            loads.append((vaddr, offset, filesz))
        elif p_type == 2:  # PT_DYNAMIC
            dynamic = (offset, filesz)
    if dynamic is None:
        return [], []
    entry = struct.Struct(end + ("qQ" if wide else "iI"))
    needed: list[int] = []
    paths: list[int] = []
    strtab = None
    for at in range(dynamic[0], dynamic[0] + dynamic[1] - entry.size + 1, entry.size):
        tag, value = entry.unpack_from(data, at)
        if tag == 0:  # DT_NULL
            break
        if tag == 1:  # DT_NEEDED
            needed.append(value)
        elif tag == 5:  # DT_STRTAB (a virtual address)
            strtab = value
        elif tag in (15, 29):  # DT_RPATH, DT_RUNPATH
            paths.append(value)
    if strtab is None:
        return [], []
    for vaddr, offset, filesz in loads:
        if vaddr <= strtab < vaddr + filesz:
            strtab = strtab - vaddr + offset
            break

    def string(at: int) -> str:
        start = strtab + at
        return data[start:data.index(b"\0", start)].decode("utf-8", "replace")

    dirs = [d for value in paths for d in string(value).split(":") if d]
    return [string(v) for v in needed], dirs


def missing_libraries(files: Iterable[str | os.PathLike],
                      loader: Loader | None = None) -> list[str]:
    """The system libraries that `files` need, directly or through bundled libraries,
    and that the dynamic loader cannot find: sonames, in the order first met.

    A needed soname found in the needing file's RUNPATH (PySide6's bundled Qt) is
    followed into; any other is asked of `loader` (default: `load_error`).
    """
    loader = loader or load_error
    missing: list[str] = []
    seen_files: set[str] = set()
    asked: set[str] = set()
    todo = [Path(f) for f in files]
    while todo:
        path = todo.pop(0)
        key = os.path.realpath(path)
        if key in seen_files:
            continue
        seen_files.add(key)
        try:
            needed, dirs = elf_dynamic(path)
        except (OSError, ValueError, IndexError, struct.error):
            continue  # unreadable or not ELF: nothing to say about it
        origin = str(path.parent)
        dirs = [d.replace("$ORIGIN", origin).replace("${ORIGIN}", origin) for d in dirs]
        for soname in needed:
            bundled = next((Path(d) / soname for d in dirs if (Path(d) / soname).is_file()),
                           None)
            if bundled is not None:
                todo.append(bundled)
            elif soname not in asked:
                asked.add(soname)
                lost = loader(soname)
                if lost and lost not in missing:
                    missing.append(lost)
    return missing


def pyside_dir() -> Path | None:
    """The installed PySide6 package folder, found without importing it."""
    try:
        spec = importlib.util.find_spec("PySide6")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0])


def qt_files(platform: str, environ: Mapping[str, str] | None = None) -> list[Path]:
    """The PySide6 modules the editor imports and the platform plugin `platform` (the
    ones present: an unusual install yields fewer, and then fewer checks)."""
    environ = os.environ if environ is None else environ
    root = pyside_dir()
    if root is None:
        return []
    files = [m for name in ("QtCore", "QtGui", "QtWidgets")
             for m in sorted(root.glob(f"{name}.*so"))[:1]]
    plugin_dir = environ.get("QT_QPA_PLATFORM_PLUGIN_PATH") or root / "Qt" / "plugins" / "platforms"
    plugin = Path(plugin_dir) / f"libq{platform}.so"
    if plugin.is_file():
        files.append(plugin)
    return files


def platform_to_check(environ: Mapping[str, str] | None = None) -> str | None:
    """The platform plugin Qt will load, when it is one we check: QT_QPA_PLATFORM's
    first entry, or xcb on an X display that is not a Wayland session (where Qt tries
    its Wayland plugin first)."""
    environ = os.environ if environ is None else environ
    chosen = environ.get("QT_QPA_PLATFORM", "").strip()
    if chosen:
        name = chosen.split(";")[0].split(":")[0].strip()
        return name or None
    if environ.get("WAYLAND_DISPLAY") or environ.get("XDG_SESSION_TYPE") == "wayland":
        return None
    return "xcb" if environ.get("DISPLAY") else None


def _on_ubuntu() -> bool:
    try:
        lines = Path("/etc/os-release").read_text().splitlines()
    except OSError:
        return False
    fields = dict(line.split("=", 1) for line in lines if "=" in line)
    ids = [fields.get("ID", "")] + fields.get("ID_LIKE", "").split()
    return "ubuntu" in [i.strip().strip('"') for i in ids]


def packages_for(sonames: Iterable[str], ubuntu: bool | None = None) -> tuple[list[str], list[str]]:
    """(Debian/Ubuntu packages for the known sonames, the sonames not in the table)."""
    ubuntu = _on_ubuntu() if ubuntu is None else ubuntu
    packages: list[str] = []
    unknown: list[str] = []
    for soname in sonames:
        name = PACKAGES.get(soname)
        if name is None:
            unknown.append(soname)
            continue
        if isinstance(name, tuple):
            name = name[1] if ubuntu else name[0]
        if name not in packages:
            packages.append(name)
    return packages, unknown


def describe(platform: str, missing: list[str], ubuntu: bool | None = None) -> str:
    """The one-line message for `missing` sonames of the `platform` plugin."""
    packages, unknown = packages_for(missing, ubuntu)
    text = f"unroll: Qt's {platform} platform plugin cannot load: missing {', '.join(missing)}."
    hints = []
    if packages:
        hints.append(f"sudo apt-get install {' '.join(packages)}")
    if unknown:
        hints.append(f"apt-file search {' '.join(unknown)} names the package")
    return f"{text} On Debian/Ubuntu: {'; '.join(hints)}"


def check(environ: Mapping[str, str] | None = None, loader: Loader | None = None) -> str | None:
    """None when the Qt platform plugin about to be used can load (or is not one this
    checks), else the one-line message naming what is missing and its packages."""
    platform = platform_to_check(environ)
    if platform is None:
        return None
    files = qt_files(platform, environ)
    if not files:
        return None
    missing = missing_libraries(files, loader)
    return describe(platform, missing) if missing else None
