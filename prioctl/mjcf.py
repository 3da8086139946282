"""Embedded MJCF from someone else's file: refuse anything that would reach outside it.

A demonstrations or law file embeds the robot MJCF, the scene MJCF and the preset, so it
alone is enough to evaluate.  MuJoCo and Pinocchio resolve every file an MJCF names
(``<include file>``, meshes, textures, height fields, skins) from their in-memory assets
first and **from disk otherwise**, so an embedded scene naming ``/etc/…``, ``../…`` or a
mesh that was not embedded would make prioctl open a file outside the one it was given
(a FIFO would even block it).  :func:`check_embedded` reads the XML as data (no entity
expansion beyond the standard library's limits, nothing opened) and refuses, in one line
and before MuJoCo or Pinocchio sees the text, every file reference that is absolute,
leaves its folder (``..``), or is not one of the embedded assets.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import PurePosixPath, PureWindowsPath

from prioctl.errors import ModelError

# elements and their attributes that name files, in MuJoCo's MJCF (3.x / 4.x)
_FILE_ATTRS: dict[str, tuple[str, ...]] = {
    "include": ("file",),
    "mesh": ("file",),
    "hfield": ("file",),
    "skin": ("file",),
    "model": ("file",),
    "texture": ("file", "fileright", "fileleft", "fileup", "filedown", "filefront", "fileback"),
    "plugin": ("file",),
}
_DIR_ATTRS = ("meshdir", "texturedir", "assetdir")  # of <compiler>


class UnsafeMJCFError(ModelError):
    """An embedded MJCF names a file outside the embedded assets."""


def _bad_path(value: str) -> str | None:
    """Why ``value`` may not be followed (None: a plain relative name)."""
    if not value.strip():
        return "is empty"
    if "\x00" in value:
        return "holds a NUL byte"
    if value.startswith(("/", "\\", "~")) or PureWindowsPath(value).drive:
        return "is an absolute path"
    parts = PurePosixPath(value.replace("\\", "/")).parts
    if ".." in parts:
        return "leaves its folder (..)"
    if "://" in value:
        return "is a URL"
    return None


def check_embedded(
    text: str, assets: Mapping[str, str], *, where: str, _seen: frozenset[str] = frozenset()
) -> None:
    """Refuse an MJCF text that names any file other than the keys of ``assets``.

    Args:
        text: the MJCF document.
        assets: the embedded files it may name (file name → text); included assets are
            checked the same way.
        where: where the text came from (``law.h5:/robot/scene``), for the message.

    Raises:
        UnsafeMJCFError: one line naming the element, the path and why it is refused.
    """
    import xml.etree.ElementTree as ET

    if "<!ENTITY" in text or "<!DOCTYPE" in text:  # before parsing: no entity expansion
        raise UnsafeMJCFError(
            f"{where}: declares a DOCTYPE or entities, which MJCF does not use; refused"
        )
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise UnsafeMJCFError(f"{where}: not well-formed MJCF XML ({exc})") from None
    for el in root.iter():
        tag = el.tag if isinstance(el.tag, str) else ""
        if tag == "compiler":
            for key in _DIR_ATTRS:
                val = el.get(key)
                if val is not None and val not in ("", ".", "./"):
                    raise UnsafeMJCFError(
                        f"{where}: <compiler {key}={val!r}> points the embedded model at a "
                        "folder on disk; an embedded model may only name the files embedded "
                        "with it"
                    )
        for key in _FILE_ATTRS.get(tag, ()):
            val = el.get(key)
            if val is None:
                continue
            why = _bad_path(val)
            allowed = ", ".join(sorted(assets)) or "none"
            if why is not None:
                raise UnsafeMJCFError(
                    f"{where}: <{tag} {key}={val!r}> {why}; an embedded model may only name "
                    f"the files embedded with it ({allowed})"
                )
            name = val[2:] if val.startswith("./") else val
            if name not in assets:
                raise UnsafeMJCFError(
                    f"{where}: <{tag} {key}={val!r}> names a file that is not embedded "
                    f"(embedded: {allowed}); refused rather than read from disk"
                )
            if tag == "include" and name not in _seen:
                check_embedded(
                    assets[name], assets, where=f"{where} → {name}", _seen=_seen | {name}
                )
