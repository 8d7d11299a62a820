"""`unroll serve BUNDLE`: a tour bundle (a folder or a .zip) on a small local web server,
for the tours whose pages cannot load their images from file:// (Pannellum, Marzipano)
(pure Python, no Qt).

The server listens on 127.0.0.1 only and serves only what lies inside the bundle: a
request path is split into names, and one that is empty, `.`, `..`, hidden (a leading
dot), or holds a backslash or NUL is refused; a folder's path is resolved with symbolic
links followed and must stay inside the folder; a zip is read member by member, never
extracted. Folders answer with their index.html, never with a listing. Every refusal is
a plain 404, which tells nothing about what exists outside.

Only the bundle's own pages may read it: a request must name this server as its Host (DNS
rebinding), and one that a browser marks as coming from a page of another origin is a 403
(see `foreign_page`). Each connection may stay silent IDLE_TIMEOUT seconds, and at most
MAX_CONNECTIONS are served at a time; the next ones wait in the listen queue, holding none
of our file descriptors. A zip is opened, and its member list checked, once; a member is
read through and checked (its size, its CRC) before its first 200, so a damaged one is a
500, never a 200 with a cut or missing body.
"""

from __future__ import annotations

import copy
import io
import mimetypes
import os
import stat
import sys
import threading
import urllib.parse
import zipfile
import zlib
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, Union

from ..base.errors import ServeError
from ..base.terminal import printable
from ..tours.bundle import SUPPORTED_COMPRESSION, entries_problem, member_limit_problem

HOST = "127.0.0.1"
DEFAULT_PORT = 8000
TYPES = {".js": "text/javascript", ".mjs": "text/javascript", ".json": "application/json",
         ".glb": "model/gltf-binary", ".webp": "image/webp"}
CHUNK = 1 << 20
# A browser sends its request at once and reads what it asked for; a connection silent this
# long (seconds) is a stalled or hostile client, and is dropped.
IDLE_TIMEOUT = 10.0


def connection_cap() -> int:
    """How many connections to serve at a time: each holds a socket and an open file, so
    half the descriptors this process may open, less a few for itself (24 under a limit of
    64; 120 under macOS's usual 256), at most 256 threads."""
    try:
        import resource
        soft = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
    except (ImportError, OSError, ValueError):  # Windows: no such limit
        return 24
    if soft == resource.RLIM_INFINITY:
        return 256
    return max(4, min(256, (soft - 16) // 2))


MAX_CONNECTIONS = connection_cap()


class DamagedError(ServeError):
    """A file of the bundle that does not read as it says (a zip member's CRC or size, a
    file changed while it was sent): one line naming it."""


def request_names(target: str) -> list[str] | None:
    """The names inside the bundle a request target asks for ([] for the top), or None
    when it names nothing that can be inside (see the module's rules)."""
    path = urllib.parse.urlsplit(target).path
    if not path.startswith("/"):
        return None
    try:
        path = urllib.parse.unquote(path, errors="strict")
    except UnicodeDecodeError:
        return None
    names = path.split("/")[1:]
    if names and names[-1] == "":
        names.pop()  # "/images/" names the folder "images"
    if any(n in ("", ".", "..") or n.startswith(".") or "\\" in n or "\x00" in n
           for n in names):
        return None
    return names


# What a site finds: ("file", key) or ("folder", key); the key is a Path in a folder and
# a member name in a zip, and only the site that made it reads it.
Found = tuple[str, Any]


class FolderSite:
    """A bundle folder: files found by their resolved path, which must stay inside."""

    def __init__(self, root: Path):
        self.root = root.resolve()

    def find(self, names: list[str]) -> Found | None:
        try:
            path = self.root.joinpath(*names).resolve(strict=True)
        except (OSError, RuntimeError, ValueError):  # missing, a loop of links, NUL
            return None
        if path != self.root and self.root not in path.parents:
            return None  # a symbolic link out of the bundle
        if path.is_dir():
            return ("folder", path)
        return ("file", path) if path.is_file() else None

    def index(self, folder: Path) -> Path | None:
        found = self.find([*folder.relative_to(self.root).parts, "index.html"])
        return found[1] if found and found[0] == "file" else None

    def open(self, path: Path):
        stream = open(path, "rb")
        return stream, os.fstat(stream.fileno()).st_size

    def note(self) -> str | None:
        return None

    def close(self) -> None:
        pass


class ZipSite:
    """A zipped bundle, read in place: only its own members, by their exact names (the
    top folder's when everything lies in one). The archive is opened and its member list
    checked once (the import's caps on entries, sizes and compression); every request
    reads from that one handle (zipfile lets threads read members of it at once)."""

    def __init__(self, archive: Path):
        self.archive = archive
        try:
            self.zip = zipfile.ZipFile(archive)
        except (OSError, zipfile.BadZipFile) as exc:
            raise ServeError(f"{archive}: not a readable zip archive ({exc})") from None
        infos = self.zip.infolist()
        problem = entries_problem(infos)
        if problem:
            self.zip.close()
            raise ServeError(f"{archive}: {problem}")
        # Members left out from the start (a 404), with why: for `note` to say once.
        self.refused = {i.filename: p for i in infos if (p := _unservable(i))}
        self.members = {i.filename.rstrip("/"): i for i in infos
                        if i.filename not in self.refused}
        tops = {name.split("/", 1)[0] for name in self.members}
        self.prefix = ""
        if "index.html" not in self.members and len(tops) == 1:
            self.prefix = f"{tops.pop()}/"
        self.folders = {name.rsplit("/", 1)[0] for name in self.members if "/" in name}
        self.checked: set[str] = set()  # members read through once and found whole
        self.damaged: dict[str, str] = {}

    def find(self, names: list[str]) -> Found | None:
        name = self.prefix + "/".join(names)
        info = self.members.get(name)
        if info is not None and not info.is_dir():
            return ("file", name)
        if not names or name in self.folders or (info is not None and info.is_dir()):
            return ("folder", name.rstrip("/"))
        return None

    def index(self, folder: str) -> str | None:
        name = f"{folder}/index.html" if folder else "index.html"
        info = self.members.get(name)
        return name if info is not None and not info.is_dir() else None

    def open(self, name: str):
        """A checked stream of the member and its size, or DamagedError: the first request
        reads it through (bounded by its declared size), so a damaged member is known
        before any 200 is sent; later ones stream it, checked again as it goes."""
        if name in self.damaged:
            raise DamagedError(self.damaged[name])
        info = self.members[name]
        if name not in self.checked:
            try:
                with CheckedMember(self.zip, info, self.archive) as whole:
                    while whole.read(CHUNK):
                        pass
            except DamagedError as exc:
                self.damaged[name] = str(exc)
                raise
            self.checked.add(name)
        return CheckedMember(self.zip, info, self.archive), info.file_size

    def note(self) -> str | None:
        """One line on the members left out, or None."""
        if not self.refused:
            return None
        some = "; ".join(f"{name!r} {why}" for name, why in list(self.refused.items())[:3])
        more = f"; and {len(self.refused) - 3} more" if len(self.refused) > 3 else ""
        return f"{self.archive}: {len(self.refused)} member(s) not served: {some}{more}"

    def close(self) -> None:
        self.zip.close()


def _unservable(info: zipfile.ZipInfo) -> str | None:
    """Why a member is left out of a served zip, or None."""
    if stat.S_ISLNK(info.external_attr >> 16):
        return "is a symbolic link"
    if info.flag_bits & 0x1:
        return "is encrypted"
    if info.compress_type not in SUPPORTED_COMPRESSION:
        return f"uses compression method {info.compress_type}"
    return member_limit_problem(info)


class CheckedMember(io.RawIOBase):
    """A zip member's bytes, checked against its central directory as they come: no more
    and no fewer than its declared size, and its CRC at the end; else DamagedError.

    zipfile would stop at the declared size, silently cutting a member that holds more, and
    check the CRC over the cut bytes only; so it is asked for one byte more than declared
    (getting it means the member lies) and its CRC is checked here."""

    def __init__(self, archive: zipfile.ZipFile, info: zipfile.ZipInfo, path: Path):
        super().__init__()
        self.info, self.where = info, f"{path}: member {info.filename!r}"
        self.count, self.crc = 0, 0
        probe = copy.copy(info)
        probe.file_size = info.file_size + 1
        probe.CRC = None  # type: ignore[assignment]  # checked here, over all that comes out
        try:
            self.member = archive.open(probe)
        except (OSError, EOFError, zipfile.BadZipFile, zlib.error, RuntimeError,
                NotImplementedError, ValueError) as exc:
            raise DamagedError(f"{self.where} cannot be read ({exc})") from None

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        if not len(buffer):
            return 0  # not the end: nothing was asked for
        try:
            data = self.member.read(len(buffer))
        except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
            raise DamagedError(f"{self.where} cannot be read ({exc})") from None
        self.count += len(data)
        size = self.info.file_size
        if self.count > size:
            raise DamagedError(f"{self.where} holds more than its declared {size} bytes")
        self.crc = zlib.crc32(data, self.crc)
        if not data and self.count < size:
            raise DamagedError(f"{self.where} ends after {self.count} of its declared {size} "
                               "bytes")
        if not data and self.crc != self.info.CRC:
            raise DamagedError(f"{self.where} fails its CRC check (damaged)")
        buffer[:len(data)] = data
        return len(data)

    def close(self) -> None:
        if not self.closed and hasattr(self, "member"):
            self.member.close()
        super().close()


Site = Union[FolderSite, ZipSite]


def site_for(bundle: Path) -> Site:
    """The bundle to serve: a folder or a .zip with an index.html at its top."""
    if bundle.is_dir():
        site: Site = FolderSite(bundle)
    elif bundle.is_file() and bundle.suffix.lower() == ".zip":
        site = ZipSite(bundle)
    elif not bundle.exists():
        raise ServeError(f"{bundle}: no such folder or file")
    else:
        raise ServeError(f"{bundle}: not a bundle (a folder, or a .zip)")
    top = site.find([])
    if top is None or site.index(top[1]) is None:
        site.close()
        raise ServeError(f"{bundle}: no index.html at its top; not a tour bundle")
    return site


class BundleHandler(BaseHTTPRequestHandler):
    server: "BundleServer"
    server_version = "Unroll"
    problem = ""  # what went wrong with this request, for its log line

    def setup(self) -> None:
        super().setup()
        self.connection.settimeout(IDLE_TIMEOUT)  # on every read and write of it

    def send_error(self, code, message=None, explain=None) -> None:
        # http.server answers a request line it cannot read as an HTTP/0.9 client would
        # expect: a bare page, no status line. Nobody speaks 0.9; every answer says its status.
        if self.request_version == "HTTP/0.9":
            self.request_version = "HTTP/1.0"
        super().send_error(code, message, explain)

    def do_GET(self) -> None:
        self.answer(body=True)

    def do_HEAD(self) -> None:
        self.answer(body=False)

    def answer(self, body: bool) -> None:
        site = self.server.site
        if not self.host_is_ours():
            self.send_error(HTTPStatus.NOT_FOUND)
            return
        self.problem = self.foreign_page() or ""
        if self.problem:
            self.send_error(HTTPStatus.FORBIDDEN, "Only the tour's own pages may read it",
                            f"Open {self.server.url} in the browser's address bar")
            return
        names = request_names(self.path)
        found = site.find(names) if names is not None else None
        if found is not None and found[0] == "folder":
            if not urllib.parse.urlsplit(self.path).path.endswith("/"):
                # Relative links in the folder's page need its URL to end in "/".
                self.send_response(HTTPStatus.MOVED_PERMANENTLY)
                self.send_header("Location", urllib.parse.urlsplit(self.path).path + "/")
                self.send_header("Content-Length", "0")
                self.end_headers()
                return
            index = site.index(found[1])
            found = ("file", index) if index is not None else None
        if found is None:
            self.send_error(HTTPStatus.NOT_FOUND)
            return
        try:
            stream, size = site.open(found[1])
        except DamagedError as exc:
            self.problem = str(exc)
            self.send_error(HTTPStatus.INTERNAL_SERVER_ERROR, "Damaged in the bundle")
            return
        except OSError:  # gone since the listing, or unreadable
            self.send_error(HTTPStatus.NOT_FOUND)
            return
        self.send(stream, size, str(found[1]), body)

    def host_is_ours(self) -> bool:
        """The Host a browser sent names this server (127.0.0.1 or localhost, our port):
        a page elsewhere that rebinds its own name to 127.0.0.1 cannot read the bundle."""
        host = self.headers.get("Host")
        if host is None:
            return True  # HTTP/1.0 without one: not a browser
        port = self.server.server_address[1]
        return host.lower() in {"127.0.0.1", "localhost", f"127.0.0.1:{port}",
                                f"localhost:{port}"}

    def foreign_page(self) -> str | None:
        """Why the request comes from a page that is not the bundle's own, or None.

        A page of any site may include our files (a script tag runs a scene's data.js and
        hands over its panoramas and depth), and its browser says so: Sec-Fetch-Site is
        "cross-site", or "same-site", which for 127.0.0.1 means another port, that is
        another program's page; an Origin or Referer names another origin. Allowed: our own
        pages ("same-origin") and the address bar, a bookmark, `webbrowser.open` ("none",
        or no header at all, as from curl and older browsers)."""
        fetch_site = self.headers.get("Sec-Fetch-Site")
        if fetch_site is not None and fetch_site.lower() not in ("same-origin", "none"):
            return f"from another site's page (Sec-Fetch-Site: {fetch_site[:100]})"
        for header in ("Origin", "Referer"):
            value = self.headers.get(header)
            if value is not None and not self.is_our_origin(value):
                return f"from another origin's page ({header}: {value[:100]})"
        return None

    def is_our_origin(self, url: str) -> bool:
        try:
            parts = urllib.parse.urlsplit(url)
            port = parts.port or 80
        except ValueError:  # a port that is no number, or out of range
            return False
        return parts.scheme == "http" and parts.hostname in ("127.0.0.1", "localhost") \
            and port == self.server.server_address[1]

    def send(self, stream, size: int, name: str, body: bool) -> None:
        """A 200 with exactly `size` bytes of `stream` (the shared way out): a stream that
        turns out shorter or longer, or damaged, ends the connection early with a log line,
        never with a traceback; so does a browser that goes away or stalls."""
        try:
            self.send_response(HTTPStatus.OK)
            suffix = Path(name).suffix.lower()
            kind = TYPES.get(suffix) or mimetypes.guess_type(name)[0] or \
                "application/octet-stream"
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(size))
            self.send_header("Cache-Control", "no-cache")  # a re-exported folder shows at once
            self.send_header("X-Content-Type-Options", "nosniff")
            # For browsers without Sec-Fetch-Site: they too refuse our files to other pages.
            self.send_header("Cross-Origin-Resource-Policy", "same-origin")
            self.end_headers()
            left = size if body else 0
            while left:
                chunk = stream.read(min(CHUNK, left))
                if not chunk:
                    raise DamagedError(f"{name}: ends after {size - left} of its {size} bytes "
                                       "(changed while being sent?)")
                self.wfile.write(chunk)
                left -= len(chunk)
            if body and stream.read(1):
                raise DamagedError(f"{name}: longer than its {size} bytes (changed while "
                                   "being sent?)")
        except DamagedError as exc:
            self.close_connection = True
            self.log_message("%s", exc)
        except OSError:
            self.close_connection = True  # the browser went away, or stalled past IDLE_TIMEOUT
        finally:
            stream.close()

    def log_error(self, format, *args) -> None:
        pass  # the request's own line says it (log_request)

    def log_request(self, code="-", size="-") -> None:
        if isinstance(code, int) and code >= 400:  # quiet while all is well
            self.log_message('"%s" %s%s', self.requestline, str(int(code)),
                             f": {self.problem}" if self.problem else "")

    def log_message(self, format, *args) -> None:
        # What a client sent (its request line) may hold ESC, BEL or NUL: never raw.
        sys.stderr.write(printable(f"{self.address_string()} {format % args}") + "\n")


class BundleServer(ThreadingHTTPServer):
    daemon_threads = True  # Ctrl+C does not wait for a browser's open connections
    request_queue_size = 128  # where connections past MAX_CONNECTIONS wait, in the kernel

    def __init__(self, site: Site, port: int):
        self.site = site
        self.places = threading.BoundedSemaphore(MAX_CONNECTIONS)
        super().__init__((HOST, port), BundleHandler)

    def get_request(self):
        # Full: accept nothing, so the next connection waits in the listen queue, not in a
        # descriptor of ours; the wait is short so that serve_forever still sees shutdown().
        if not self.places.acquire(timeout=0.2):
            raise OSError("all places taken")  # serve_forever's loop simply tries again
        try:
            return super().get_request()
        except BaseException:
            self.places.release()
            raise

    def shutdown_request(self, request) -> None:  # once per accepted connection
        try:
            super().shutdown_request(request)
        finally:
            self.places.release()

    def server_close(self) -> None:
        super().server_close()
        self.site.close()

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.server_address[1]}/"


def make_server(bundle, port: int | None = None) -> BundleServer:
    """A server of `bundle` on 127.0.0.1:`port` (None: DEFAULT_PORT, or any free port when
    that one is taken; 0: any free port), listening but not yet serving."""
    site = site_for(Path(bundle))
    problem: OSError | None = None
    for candidate in ([DEFAULT_PORT, 0] if port is None else [port]):
        try:
            return BundleServer(site, candidate)
        except OSError as exc:
            problem = exc
    assert problem is not None
    site.close()
    raise ServeError(f"cannot listen on {HOST} port {DEFAULT_PORT if port is None else port} "
                     f"({problem.strerror or problem}); "
                     "choose another with --port (0: any free port)")
