"""``fleet.kml``: KML 2.2 for Google Earth.

Per UAV a ``gx:Track`` (a ``<when>`` per waypoint, then a ``<gx:coord>`` "lon lat alt" per waypoint; Google Earth
interpolates linearly between them, as the plan flies, and its time slider animates the fleet) and a plain
``LineString`` of the same waypoints; both with altitude mode ``relativeToGround``. Element order follows the
OGC KML 2.2 schema and Google's gx extension schema (``kml22gx.xsd``), which ``fleet.kml`` validates against.
Mission time zero is shown as :data:`KML_EPOCH`.
"""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

from ..files import uav_label

__all__ = ["kml_text", "KML_EPOCH", "KML_NS", "GX_NS"]

KML_NS = "http://www.opengis.net/kml/2.2"
GX_NS = "http://www.google.com/kml/ext/2.2"
KML_EPOCH = datetime(2000, 1, 1, tzinfo=timezone.utc)
"""The instant shown for mission time t = 0 (KML needs absolute times; the plan has none)."""


def _k(tag):
    return f"{{{KML_NS}}}{tag}"


def _sub(parent, tag, text=None, ns=KML_NS):
    from lxml import etree

    e = etree.SubElement(parent, f"{{{ns}}}{tag}")
    if text is not None:
        e.text = text
    return e


def _when(t_s: float) -> str:
    return (KML_EPOCH + timedelta(seconds=round(float(t_s), 3))).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def kml_text(geo, title: str) -> str:
    """KML text for per-UAV ``(t_s, lat_deg, lon_deg, rel_alt_m)`` arrays ``geo``."""
    n = len(geo)
    from lxml import etree  # the export extra; imported only when writing KML

    root = etree.Element(_k("kml"), nsmap={None: KML_NS, "gx": GX_NS})
    doc = _sub(root, "Document")
    _sub(doc, "name", title)
    _sub(doc, "description", f"{n} UAVs; altitudes in metres above home; t = 0 is shown as {_when(0.0)}")
    style = _sub(doc, "Style")
    style.set("id", "uav")
    _sub(_sub(style, "IconStyle"), "scale", "0.6")
    ls = _sub(style, "LineStyle")
    _sub(ls, "color", "ff00c8ff")
    _sub(ls, "width", "2")
    tracks = _sub(doc, "Folder")
    _sub(tracks, "name", "timed tracks (use the time slider)")
    paths = _sub(doc, "Folder")
    _sub(paths, "name", "paths")
    for i, (t, lat, lon, alt) in enumerate(geo):
        label = uav_label(i + 1, n)
        pm = _sub(tracks, "Placemark")
        _sub(pm, "name", f"UAV {label}")
        _sub(pm, "styleUrl", "#uav")
        tr = _sub(pm, "Track", ns=GX_NS)
        _sub(tr, "altitudeMode", "relativeToGround")
        for tk in t:
            _sub(tr, "when", _when(tk))
        for la, lo, al in zip(lat, lon, alt):
            _sub(tr, "coord", f"{lo:.9f} {la:.9f} {al:.4f}", ns=GX_NS)
        pm2 = _sub(paths, "Placemark")
        _sub(pm2, "name", f"UAV {label} path")
        _sub(pm2, "styleUrl", "#uav")
        line = _sub(pm2, "LineString")
        _sub(line, "altitudeMode", "relativeToGround")
        _sub(line, "coordinates", " ".join(f"{lo:.9f},{la:.9f},{al:.4f}" for la, lo, al in zip(lat, lon, alt)))
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True).decode("utf-8")
