"""Surveyed plant maps (CSV or GeoJSON) -> plant positions in a local metric frame, and the scene
graph (layers 3-6) built from them by the scene-level reasoning.

Accepted inputs:

* CSV with a header ``x,y[,z][,id][,crop]`` in metres (``easting``/``northing`` accepted), or
  ``lat,lon[,id][,crop]`` in degrees (``latitude``/``longitude``/``long``/``lng`` accepted);
  the id column may also be called ``name``, ``plant``, ``vine`` or ``<anything> id``;
* GeoJSON FeatureCollection of Point features (``[lon, lat]`` WGS84, RFC 7946), properties ``id``
  (or ``name`` / the first property whose name ends in ``id``) and ``crop`` optional.

Geographic coordinates are converted to a local east-north frame around their mean with the
local tangent-plane (equirectangular) approximation on the WGS84 ellipsoid: east = N cos(lat0) dlon,
north = M dlat (M, N the meridional and prime-vertical radii at lat0).  Its error grows as
d^2 tan(lat0) / R: about 1 mm at 100 m and 3 cm at 1 km from the mean at 53 deg latitude.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3

_X = ("x", "easting", "east", "e")
_Y = ("y", "northing", "north", "n")
_Z = ("z", "height", "alt", "altitude", "elevation")
_LAT = ("lat", "latitude")
_LON = ("lon", "long", "longitude", "lng")
_ID = ("id", "name", "plant", "vine", "plant_id")
_CROP = ("crop",)


@dataclass
class SurveyPlants:
    """Plants of a survey in a local metric frame (x east, y north, z up)."""

    positions: np.ndarray
    names: list[str]
    crops: list[str | None]
    origin_latlon: tuple[float, float] | None
    """(lat, lon) of the local frame's origin for geographic input, else None."""
    warnings: list[str]


def latlon_to_local(lat: np.ndarray, lon: np.ndarray, lat0: float | None = None,
                    lon0: float | None = None) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """Degrees -> local (east, north) metres around (lat0, lon0) (default: the mean)."""
    lat = np.asarray(lat, float)
    lon = np.asarray(lon, float)
    lat0 = float(np.mean(lat)) if lat0 is None else lat0
    lon0 = float(np.mean(lon)) if lon0 is None else lon0
    phi = math.radians(lat0)
    s2 = 1.0 - _WGS84_E2 * math.sin(phi) ** 2
    n_rad = _WGS84_A / math.sqrt(s2)
    m_rad = _WGS84_A * (1.0 - _WGS84_E2) / s2 ** 1.5
    east = np.radians(lon - lon0) * n_rad * math.cos(phi)
    north = np.radians(lat - lat0) * m_rad
    return east, north, (lat0, lon0)


def _pick(header: list[str], names: tuple[str, ...]) -> int | None:
    for i, h in enumerate(header):
        if h in names:
            return i
    return None


def read_csv(path: str | Path) -> SurveyPlants:
    path = Path(path)
    with path.open(newline="", encoding="utf-8-sig") as fh:
        rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    if len(rows) < 2:
        raise ValueError(f"{path}: expected a header line and at least one plant")
    header = [h.strip().lower() for h in rows[0]]
    ix, iy, iz = _pick(header, _X), _pick(header, _Y), _pick(header, _Z)
    ilat, ilon = _pick(header, _LAT), _pick(header, _LON)
    iid = _pick(header, _ID)
    if iid is None:
        iid = next((i for i, h in enumerate(header) if h.endswith(" id") or h.endswith("_id")), None)
    icrop = _pick(header, _CROP)
    geo = ilat is not None and ilon is not None
    if not geo and (ix is None or iy is None):
        raise ValueError(f"{path}: header {rows[0]} has neither x,y (metres) nor lat,lon (degrees) columns")
    names, crops, a, b, z = [], [], [], [], []
    for k, r in enumerate(rows[1:], start=2):
        try:
            a.append(float(r[ilat if geo else ix]))
            b.append(float(r[ilon if geo else iy]))
            z.append(float(r[iz]) if iz is not None and not geo and r[iz].strip() else 0.0)
        except (ValueError, IndexError) as exc:
            raise ValueError(f"{path}:{k}: expected numeric coordinates, got {r}") from exc
        names.append(r[iid].strip() if iid is not None and iid < len(r) else str(k - 2))
        crops.append((r[icrop].strip() or None) if icrop is not None and icrop < len(r) else None)
    return _finish(path, np.array(a), np.array(b), np.array(z), names, crops, geo)


def read_geojson(path: str | Path) -> SurveyPlants:
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read GeoJSON ({exc})") from exc
    feats = doc.get("features") if isinstance(doc, dict) else None
    if not isinstance(feats, list):
        raise ValueError(f"{path}: expected a GeoJSON FeatureCollection with 'features'")
    lon, lat, z, names, crops = [], [], [], [], []
    for k, f in enumerate(feats):
        geom = (f or {}).get("geometry") or {}
        if geom.get("type") != "Point":
            continue
        c = geom.get("coordinates") or []
        if len(c) < 2:
            raise ValueError(f"{path}: feature {k}: Point without [lon, lat] coordinates")
        lon.append(float(c[0]))
        lat.append(float(c[1]))
        z.append(0.0)
        props = f.get("properties") or {}
        key = next((p for p in ("id", "name") if p in props), None)
        if key is None:
            key = next((p for p in props if str(p).lower().endswith("id")), None)
        if key is None:  # e.g. {"Point": "ROW01POLE01"}: the first text property
            key = next((p for p, v in props.items() if isinstance(v, str)), None)
        names.append(str(props[key]) if key is not None else str(len(names)))
        crops.append(props.get("crop") or None)
    if not lat:
        raise ValueError(f"{path}: no Point features")
    return _finish(path, np.array(lat), np.array(lon), np.array(z), names, crops, True)


def _finish(path, a, b, z, names, crops, geo) -> SurveyPlants:
    warnings = []
    seen: dict[str, int] = {}
    for k, name in enumerate(names):  # node names must be unique: repeated ids get a suffix
        seen[name] = seen.get(name, 0) + 1
        if seen[name] > 1:
            names[k] = f"{name}~{seen[name]}"
            warnings.append(f"{path}: plant id {name!r} repeated, renamed {names[k]!r}")
    if geo:
        if np.any(np.abs(a) > 90) or np.any(np.abs(b) > 180):
            raise ValueError(f"{path}: latitude/longitude out of range (degrees expected)")
        east, north, origin = latlon_to_local(a, b)
        return SurveyPlants(np.column_stack([east, north, z]), names, crops, origin, warnings)
    return SurveyPlants(np.column_stack([a, b, z]), names, crops, None, warnings)


def read_survey(path: str | Path) -> SurveyPlants:
    """Read a plant map; the format is chosen by the extension (.csv, .geojson / .json)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        return read_csv(path)
    if suffix in (".geojson", ".json"):
        return read_geojson(path)
    raise ValueError(f"{path}: unknown plant map format {suffix!r} (expected .csv or .geojson)")


def build_graph(plants: SurveyPlants, config=None, method: str = "coral"):
    """Scene graph of a surveyed field: plant nodes (layer 3, named by their survey id) and the
    planting lines, rows and sections reasoned from them (layers 4-6) with their edges; ``method``
    is the planting-line search (``osiris_ros.reasoning.scene.METHODS``).

    Returns ``(SceneGraph, SceneStructure)``."""
    from osiris_ros.graph.scene_graph import Layer, PlantAttrs, SceneGraph
    from osiris_ros.graph.updater import line_attrs, row_attrs, section_attrs

    from .scene import reason

    st = reason(plants.positions, np.arange(len(plants.names)), plants.crops, config, method=method)
    g = SceneGraph()
    g.begin_update()
    plant_nodes = []
    for p, name, crop in zip(plants.positions, plants.names, plants.crops, strict=True):
        attrs = PlantAttrs(bbox_min=tuple(p), bbox_max=tuple(p), crop=crop or "")
        plant_nodes.append(g.upsert_node(Layer.PLANTS, None, tuple(p), attrs, name=name))
    line_nodes = {}
    for ln in st.lines:
        node = g.upsert_node(Layer.LINES, None, tuple(st.line_position[ln.id]),
                             line_attrs(ln, st.line_crop[ln.id]), name=ln.id)
        line_nodes[ln.id] = node
        for i in ln.plants:
            g.add_edge(node, plant_nodes[i])
    row_nodes = {}
    for r in st.rows:
        node = g.upsert_node(Layer.ROWS, None, tuple(st.row_position[r.id]), row_attrs(r, st.line_crop),
                             name=r.id)
        row_nodes[r.id] = node
        for line_id in r.lines:
            g.add_edge(node, line_nodes[line_id])
    for s in st.sections:
        node = g.upsert_node(Layer.SECTIONS, None, tuple(st.section_position[s.id]), section_attrs(s),
                             name=s.id)
        for rid in s.rows:
            g.add_edge(node, row_nodes[rid])
    g.end_update()
    return g, st
