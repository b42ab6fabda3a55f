"""Reading back the animation that ``Meshcat.StaticHtml()`` embeds (for the tests)."""

import base64
import io
import re

import msgpack


def recorded_animation(html: str) -> dict:
    """The ``set_animation`` command that ``Meshcat.StaticHtml()`` embedded (msgpack in a
    base64 data URL), as a dict."""
    for payload in re.findall(r'octet-binary;base64,([^"]+)"', html):
        unpacker = msgpack.Unpacker(
            io.BytesIO(base64.b64decode(payload)), raw=False, strict_map_key=False
        )
        message = next(unpacker)
        if isinstance(message, dict) and message.get("type") == "set_animation":
            return message
    raise AssertionError("the HTML holds no recorded animation")


def keyframes(html: str) -> dict[str, list[tuple[float, list[float]]]]:
    """Meshcat path -> (time, position) keyframes of its position track."""
    tracks = {}
    for entry in recorded_animation(html)["animations"]:
        for track in entry["clip"]["tracks"]:
            if track["name"] == ".position":
                tracks[entry["path"]] = [(k["time"], k["value"]) for k in track["keys"]]
    return tracks
