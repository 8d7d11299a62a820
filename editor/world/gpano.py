"""Google's GPano XMP metadata in JPEG files: write it, read it (no XML parser needed).

An exported JPEG carries an APP1 XMP packet that says it is an equirectangular
360° image (full-pano and cropped-area sizes, heading), so photo sites and
viewers open it as a panorama. Reading accepts both the attribute and the
element form of the properties, from any APP1 XMP segment.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

XMP_HEADER = b"http://ns.adobe.com/xap/1.0/\x00"
FIELDS = ("ProjectionType", "UsePanoramaViewer", "FullPanoWidthPixels", "FullPanoHeightPixels",
          "CroppedAreaImageWidthPixels", "CroppedAreaImageHeightPixels", "CroppedAreaLeftPixels",
          "CroppedAreaTopPixels", "PoseHeadingDegrees")


@dataclass(frozen=True)
class GPano:
    full_width: int
    full_height: int
    cropped_width: int
    cropped_height: int
    left: int = 0
    top: int = 0
    heading: float | None = None
    projection: str = "equirectangular"

    @property
    def is_cropped(self) -> bool:
        return (self.cropped_width, self.cropped_height) != (self.full_width, self.full_height)


def xmp_packet(width: int, height: int, heading: float = 0.0) -> bytes:
    props = {"ProjectionType": "equirectangular", "UsePanoramaViewer": "True",
             "FullPanoWidthPixels": width, "FullPanoHeightPixels": height,
             "CroppedAreaImageWidthPixels": width, "CroppedAreaImageHeightPixels": height,
             "CroppedAreaLeftPixels": 0, "CroppedAreaTopPixels": 0,
             "PoseHeadingDegrees": f"{heading % 360.0:.1f}"}
    attrs = "\n    ".join(f'GPano:{k}="{v}"' for k, v in props.items())
    xml = ('<?xpacket begin="\ufeff" id="W5M0MpCehiHzreSzNTczkc9d"?>\n'
           '<x:xmpmeta xmlns:x="adobe:ns:meta/">\n'
           ' <rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">\n'
           '  <rdf:Description rdf:about=""\n'
           '    xmlns:GPano="http://ns.google.com/photos/1.0/panorama/"\n'
           f'    {attrs}/>\n'
           ' </rdf:RDF>\n'
           '</x:xmpmeta>\n'
           '<?xpacket end="w"?>')
    return xml.encode("utf-8")


def add_to_jpeg(jpeg: bytes, width: int, height: int, heading: float = 0.0) -> bytes:
    """The JPEG with a GPano XMP APP1 segment after SOI (and after JFIF APP0, if any)."""
    if jpeg[:2] != b"\xff\xd8":
        raise ValueError("not a JPEG stream")
    payload = XMP_HEADER + xmp_packet(width, height, heading)
    segment = b"\xff\xe1" + (len(payload) + 2).to_bytes(2, "big") + payload
    pos = 2
    if jpeg[2:4] == b"\xff\xe0":  # keep JFIF first, as readers expect
        pos = 4 + int.from_bytes(jpeg[4:6], "big")
    return jpeg[:pos] + segment + jpeg[pos:]


def xmp_segments(jpeg: bytes):
    """The XMP packets of a JPEG's APP1 segments (stops at the start of scan)."""
    if jpeg[:2] != b"\xff\xd8":
        return
    pos = 2
    while pos + 4 <= len(jpeg) and jpeg[pos] == 0xFF:
        marker = jpeg[pos + 1]
        if marker in (0xD9, 0xDA):  # end of image / start of scan
            return
        length = int.from_bytes(jpeg[pos + 2:pos + 4], "big")
        body = jpeg[pos + 4:pos + 2 + length]
        if marker == 0xE1 and body.startswith(XMP_HEADER):
            yield body[len(XMP_HEADER):]
        pos += 2 + length


def _field(xml: str, name: str):
    m = re.search(rf'GPano:{name}\s*=\s*"([^"]*)"', xml) or \
        re.search(rf"GPano:{name}\s*=\s*'([^']*)'", xml) or \
        re.search(rf"<GPano:{name}>([^<]*)</GPano:{name}>", xml)
    return m.group(1).strip() if m else None


def read(jpeg: bytes) -> GPano | None:
    """The GPano properties of a JPEG, or None if it has none."""
    for packet in xmp_segments(jpeg):
        xml = packet.decode("utf-8", "replace")
        values = {f: _field(xml, f) for f in FIELDS}
        if values["ProjectionType"] is None and values["FullPanoWidthPixels"] is None:
            continue

        def num(key, default=None, kind=int):
            v = values.get(key)
            try:
                x = float(v) if v is not None else None
            except ValueError:
                return default
            # inf, nan or absurd sizes are not a panorama's: treat the field as absent
            return kind(x) if x is not None and math.isfinite(x) and abs(x) < 1e9 else default
        cw, ch = num("CroppedAreaImageWidthPixels"), num("CroppedAreaImageHeightPixels")
        fw, fh = num("FullPanoWidthPixels", cw), num("FullPanoHeightPixels", ch)
        if None in (cw, ch, fw, fh):
            continue
        return GPano(fw, fh, cw, ch, num("CroppedAreaLeftPixels", 0),
                     num("CroppedAreaTopPixels", 0), num("PoseHeadingDegrees", None, float),
                     values["ProjectionType"] or "equirectangular")
    return None
