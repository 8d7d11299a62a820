"""editor.qt.qt_check: naming the system libraries Qt's platform plugin cannot load.

No display is needed: the ELF reading runs on small ELF files written here (and on the
installed PySide6 plugin), and the dynamic loader is replaced by a fake one.
"""

import struct
import sys

import pytest

from editor import main as entry
from editor.qt import qt_check


def write_elf(path, needed, runpath=None, wide=True, end="<"):
    """A minimal shared-object ELF: one PT_LOAD, one PT_DYNAMIC, a string table."""
    names = list(needed) + ([runpath] if runpath else [])
    strtab = b"\0"
    offsets = []
    for name in names:
        offsets.append(len(strtab))
        strtab += name.encode() + b"\0"
    ehsize, phentsize = (64, 56) if wide else (52, 32)
    phoff = ehsize
    dyn_at = phoff + 2 * phentsize
    entry_fmt = end + ("qQ" if wide else "iI")
    entries = [(1, off) for off in offsets[:len(needed)]]
    if runpath:
        entries.append((29, offsets[-1]))
    vaddr = 0x10000  # the strings are found through the PT_LOAD mapping, not as offsets
    str_at = dyn_at + (len(entries) + 2) * struct.calcsize(entry_fmt)
    entries += [(5, vaddr + str_at), (0, 0)]
    dynamic = b"".join(struct.pack(entry_fmt, *e) for e in entries)
    size = str_at + len(strtab)
    ident = b"\x7fELF" + bytes([2 if wide else 1, 1 if end == "<" else 2, 1]) + bytes(9)
    if wide:
        header = ident + struct.pack(end + "HHIQQQIHHHHHH", 3, 62, 1, 0, phoff, 0, 0,
                                     ehsize, phentsize, 2, 64, 0, 0)
        load = struct.pack(end + "IIQQQQQQ", 1, 5, 0, vaddr, vaddr, size, size, 0x1000)
        dyn = struct.pack(end + "IIQQQQQQ", 2, 6, dyn_at, vaddr + dyn_at, vaddr + dyn_at,
                          len(dynamic), len(dynamic), 8)
    else:
        header = ident + struct.pack(end + "HHIIIIIHHHHHH", 3, 3, 1, 0, phoff, 0, 0,
                                     ehsize, phentsize, 2, 40, 0, 0)
        load = struct.pack(end + "IIIIIIII", 1, 0, vaddr, vaddr, size, size, 5, 0x1000)
        dyn = struct.pack(end + "IIIIIIII", 2, dyn_at, vaddr + dyn_at, vaddr + dyn_at,
                          len(dynamic), len(dynamic), 6, 4)
    path.write_bytes(header + load + dyn + dynamic + strtab)
    return path


@pytest.mark.parametrize("wide,end", [(True, "<"), (False, "<"), (True, ">"), (False, ">")])
def test_elf_dynamic_reads_needed_and_runpath(tmp_path, wide, end):
    f = write_elf(tmp_path / "libx.so", ["libxcb.so.1", "libGL.so.1"], "$ORIGIN/../lib:/opt",
                  wide=wide, end=end)
    assert qt_check.elf_dynamic(f) == (["libxcb.so.1", "libGL.so.1"], ["$ORIGIN/../lib", "/opt"])


def test_elf_dynamic_refuses_a_file_that_is_not_elf(tmp_path):
    (tmp_path / "libqxcb.so").write_text("not a library")
    with pytest.raises(ValueError):
        qt_check.elf_dynamic(tmp_path / "libqxcb.so")


def fake_pyside(tmp_path):
    """PySide6's layout: the plugin needs a bundled Qt library (through its RUNPATH),
    which needs system libraries; the module needs one more."""
    root = tmp_path / "PySide6"
    (root / "Qt" / "plugins" / "platforms").mkdir(parents=True)
    (root / "Qt" / "lib").mkdir()
    write_elf(root / "Qt" / "plugins" / "platforms" / "libqxcb.so",
              ["libQt6XcbQpa.so.6", "libxcb.so.1", "libc.so.6"], "$ORIGIN/../../lib")
    write_elf(root / "Qt" / "lib" / "libQt6XcbQpa.so.6",
              ["libxcb-cursor.so.0", "libxcb.so.1", "libunknown-thing.so.3"], "$ORIGIN")
    write_elf(root / "QtWidgets.abi3.so", ["libEGL.so.1"], "$ORIGIN/Qt/lib")
    return root


def test_missing_libraries_follows_bundled_libraries_and_asks_once(tmp_path):
    root = fake_pyside(tmp_path)
    asked = []

    def loader(soname):
        asked.append(soname)
        return soname if soname in ("libxcb-cursor.so.0", "libunknown-thing.so.3") else None

    files = [root / "QtWidgets.abi3.so", root / "Qt/plugins/platforms/libqxcb.so"]
    assert qt_check.missing_libraries(files, loader) == ["libxcb-cursor.so.0",
                                                         "libunknown-thing.so.3"]
    # the bundled Qt library is read, not loaded; each system library is asked once
    assert sorted(asked) == sorted(["libEGL.so.1", "libxcb.so.1", "libc.so.6",
                                    "libxcb-cursor.so.0", "libunknown-thing.so.3"])


def test_check_names_the_missing_libraries_and_their_packages(tmp_path, monkeypatch):
    root = fake_pyside(tmp_path)
    monkeypatch.setattr(qt_check, "pyside_dir", lambda: root)
    monkeypatch.setattr(qt_check, "_on_ubuntu", lambda: False)
    # the default loader, replaced: libxcb-cursor is missing
    monkeypatch.setattr(qt_check, "load_error",
                        lambda s: s if s in ("libxcb-cursor.so.0", "libunknown-thing.so.3")
                        else None)
    message = qt_check.check({"DISPLAY": ":99"})
    assert message.startswith("unroll: Qt's xcb platform plugin cannot load: missing "
                              "libxcb-cursor.so.0, libunknown-thing.so.3.")
    assert "sudo apt-get install libxcb-cursor0;" in message
    assert "apt-file search libunknown-thing.so.3" in message
    assert "\n" not in message
    monkeypatch.setattr(qt_check, "load_error", lambda s: None)
    assert qt_check.check({"DISPLAY": ":99"}) is None


def test_a_missing_dependency_of_a_present_library_is_the_one_named(tmp_path, monkeypatch):
    # dlopen("libxcb-cursor.so.0") fails naming the library *it* lacks
    def cdll(name):
        raise OSError("libxcb-render-util.so.0: cannot open shared object file: "
                      "No such file or directory")
    monkeypatch.setattr(qt_check.ctypes, "CDLL", cdll)
    assert qt_check.load_error("libxcb-cursor.so.0") == "libxcb-render-util.so.0"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="ELF and glibc's loader")
def test_the_real_loader():
    assert qt_check.load_error("libc.so.6") is None
    assert qt_check.load_error("libunroll-not-there.so.7") == "libunroll-not-there.so.7"


def test_which_plugin_is_checked():
    pick = qt_check.platform_to_check
    assert pick({"DISPLAY": ":0"}) == "xcb"
    assert pick({}) is None
    assert pick({"DISPLAY": ":0", "WAYLAND_DISPLAY": "wayland-0"}) is None  # Qt tries wayland
    assert pick({"DISPLAY": ":0", "XDG_SESSION_TYPE": "wayland"}) is None
    assert pick({"QT_QPA_PLATFORM": "xcb"}) == "xcb"
    assert pick({"QT_QPA_PLATFORM": "xcb:display=:1"}) == "xcb"
    assert pick({"QT_QPA_PLATFORM": "offscreen", "DISPLAY": ":0"}) == "offscreen"
    assert pick({"QT_QPA_PLATFORM": "wayland;xcb"}) == "wayland"


def test_ubuntu_names_differ_only_where_renamed():
    assert qt_check.packages_for(["libglib-2.0.so.0", "libgthread-2.0.so.0", "libEGL.so.1"],
                                 ubuntu=True) == (["libglib2.0-0t64", "libegl1"], [])
    assert qt_check.packages_for(["libglib-2.0.so.0", "libnope.so.1"],
                                 ubuntu=False) == (["libglib2.0-0"], ["libnope.so.1"])


def test_the_table_covers_what_the_installed_plugins_need():
    """Every system library the installed PySide6's xcb and offscreen plugins (and the
    modules the editor imports) need is in the table, but for the C/C++ runtime."""
    runtime = {"libc.so.6", "libm.so.6", "libgcc_s.so.1", "libstdc++.so.6", "libdl.so.2",
               "libpthread.so.0", "librt.so.1", "ld-linux-x86-64.so.2",
               "ld-linux-aarch64.so.1"}
    for platform in ("xcb", "offscreen"):
        files = qt_check.qt_files(platform, {})
        if len(files) < 4:
            pytest.skip("no PySide6 wheel layout here")
        system = qt_check.missing_libraries(files, loader=lambda s: s)  # "all missing"
        assert "libxkbcommon.so.0" in system
        assert set(system) - runtime <= set(qt_check.PACKAGES), set(system) - runtime


def test_unroll_prints_the_line_instead_of_starting_qt(monkeypatch, capsys):
    """`unroll` on an X display whose xcb plugin lacks a library: one line, exit 1, and
    Qt is never started (the real check on the installed PySide6, a fake loader)."""
    if len(qt_check.qt_files("xcb", {})) < 4:
        pytest.skip("no PySide6 wheel layout here")
    monkeypatch.delenv("QT_QPA_PLATFORM", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.delenv("XDG_SESSION_TYPE", raising=False)
    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setattr(qt_check, "_on_ubuntu", lambda: False)
    monkeypatch.setattr(qt_check, "load_error",
                        lambda s: s if s == "libxcb-cursor.so.0" else None)
    assert entry.main([]) == 1
    err = capsys.readouterr().err
    assert err == ("unroll: Qt's xcb platform plugin cannot load: missing libxcb-cursor.so.0. "
                   "On Debian/Ubuntu: sudo apt-get install libxcb-cursor0\n")


def test_the_smoke_test_names_what_a_fresh_system_lacks(monkeypatch, capsys):
    """Found on a fresh Debian: `unroll --smoke-test` gave an ImportError traceback where
    `unroll` names the libraries."""
    if len(qt_check.qt_files("offscreen", {"QT_QPA_PLATFORM": "offscreen"})) < 2:
        pytest.skip("no PySide6 wheel layout here")
    monkeypatch.setenv("QT_QPA_PLATFORM", "offscreen")
    monkeypatch.setattr(qt_check, "_on_ubuntu", lambda: False)
    monkeypatch.setattr(qt_check, "load_error", lambda s: s if s == "libGL.so.1" else None)
    assert entry.main(["--smoke-test", "/tmp/never-written.png"]) == 1
    err = capsys.readouterr().err
    assert "missing libGL.so.1" in err and err.count("\n") == 1
