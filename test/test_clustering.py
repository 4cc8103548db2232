"""Euclidean clustering of produce vertices and Hydra-style merging across keyframes (III-C)."""

import json
from dataclasses import replace

import numpy as np
import pytest

from osiris_ros.objects import messages
from osiris_ros.objects.clustering import (
    ClusteringConfig,
    ObjectSegmenter,
    euclidean_cluster_labels,
    extract_clusters,
    join_close,
    split_plants,
    vertices_for_area,
)
from osiris_ros.objects.objects import VertexSet

PLANT, FRUIT, SOIL = 3, 4, 1


def bush(center, radius=0.3, n=600, seed=0, azimuth=(-np.pi, np.pi)):
    """Points on the surface of a spherical bush, restricted to an azimuth range (a partial view)."""
    rng = np.random.default_rng(seed)
    az = rng.uniform(*azimuth, n)
    el = np.arcsin(rng.uniform(-1, 1, n))
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    return np.asarray(center, dtype=float) + radius * d


def line_of_bushes(k=5, spacing=1.0, **kw):
    return [bush((i * spacing, 0.0, 0.5), seed=i, **kw) for i in range(k)]


def stack(parts, label=PLANT, id0=0):
    pts = np.concatenate(parts)
    return pts, np.full(len(pts), label), np.arange(id0, id0 + len(pts))


def test_exact_cluster_count_and_geometry():
    parts = line_of_bushes(5)
    pts, lab, ids = stack(parts)
    clusters = extract_clusters(pts, lab, ids, ClusteringConfig(cluster_tolerance=0.22))
    assert len(clusters) == 5
    centroids = sorted((c.centroid for c in clusters), key=lambda c: c[0])
    for i, c in enumerate(centroids):
        np.testing.assert_allclose(c, [i * 1.0, 0.0, 0.5], atol=0.03)
    for c, part in zip(sorted(clusters, key=lambda c: c.centroid[0]), parts, strict=True):
        np.testing.assert_allclose(c.bbox_min, part.min(axis=0))
        np.testing.assert_allclose(c.bbox_max, part.max(axis=0))
        assert len(c) == 600


def test_non_produce_labels_ignored_and_fruit_joins_its_bush():
    pts, lab, ids = stack(line_of_bushes(3))
    # soil plane touching every bush, posts between bushes: must not bridge or form objects
    gx, gy = np.meshgrid(np.arange(-0.5, 2.5, 0.05), np.arange(-0.5, 0.5, 0.05))
    soil = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.2)], axis=1)
    posts = np.array([[0.5, 0.0, z] for z in np.arange(0.0, 1.0, 0.05)] * 3)
    fruit = bush((1.0, 0.0, 0.5), radius=0.32, n=100, seed=9)
    all_pts = np.concatenate([pts, soil, posts, fruit])
    all_lab = np.concatenate([lab, np.full(len(soil), SOIL), np.full(len(posts), 5), np.full(100, FRUIT)])
    all_ids = np.arange(len(all_pts))
    clusters = extract_clusters(all_pts, all_lab, all_ids, ClusteringConfig())
    assert len(clusters) == 3
    members = np.concatenate([c.vertex_ids for c in clusters])
    assert set(members.tolist()) == set(ids.tolist()) | set(range(len(all_pts) - 100, len(all_pts)))
    middle = min(clusters, key=lambda c: abs(c.centroid[0] - 1.0))
    assert len(middle) == 700 and middle.label == PLANT
    assert set(np.unique(middle.labels).tolist()) == {PLANT, FRUIT}


def test_cluster_tolerance_is_the_joining_distance():
    a = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]])
    b = a + [0.2 + 0.15, 0, 0]  # nearest pair 0.15 m apart
    pts = np.concatenate([a, b])
    assert euclidean_cluster_labels(pts, 0.16).tolist() == [0, 0, 0, 0, 0, 0]
    assert euclidean_cluster_labels(pts, 0.14).tolist() == [0, 0, 0, 1, 1, 1]
    # two bushes 0.4 m apart (surfaces 1.0 - 2*0.3): one object at 0.45 m, two at 0.22 m
    p, lab, ids = stack(line_of_bushes(2))
    assert len(extract_clusters(p, lab, ids, ClusteringConfig(cluster_tolerance=0.45))) == 1
    assert len(extract_clusters(p, lab, ids, ClusteringConfig(cluster_tolerance=0.22))) == 2


def test_min_and_max_plant_area():
    # 600 vertices per bush, 10 on the stray one; at 0.05 m spacing 1.5 vertices per 0.0025 m²
    p, lab, ids = stack([*line_of_bushes(2), bush((5, 0, 0.5), n=10, seed=3)])
    cfg = ClusteringConfig(vertex_spacing=0.05, min_plant_area=20 * 0.0025 / 1.5)
    assert cfg.min_vertices == 20
    assert len(extract_clusters(p, lab, ids, cfg)) == 2
    assert len(extract_clusters(p, lab, ids, replace(cfg, min_plant_area=5 * 0.0025 / 1.5))) == 3
    small = replace(cfg, min_plant_area=5 * 0.0025 / 1.5, max_plant_area=100 * 0.0025 / 1.5)
    assert len(extract_clusters(p, lab, ids, small)) == 1
    with pytest.raises(ValueError, match="max_plant_area"):
        ClusteringConfig(min_plant_area=0.5, max_plant_area=0.2)
    with pytest.raises(ValueError, match="cluster_tolerance"):
        ClusteringConfig(cluster_tolerance=0.0)
    with pytest.raises(ValueError, match="vertex_spacing"):
        vertices_for_area(0.1, 0.0)


def sphere_mesh_vertices(radius: float, voxel: float) -> np.ndarray:
    """Vertices of the marching-cubes mesh (as mapping/mesh.py makes it) of a sphere's distance field."""
    from skimage.measure import marching_cubes

    g = np.arange(-1.0, 1.0 + voxel / 2, voxel)
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    verts, *_ = marching_cubes(np.sqrt(x**2 + y**2 + z**2) - radius, 0.0, spacing=(voxel,) * 3)
    return verts


@pytest.mark.parametrize("voxel", [0.05, 0.1])
def test_plant_area_means_the_same_surface_at_any_voxel_size(voxel):
    # a 0.8 m sphere (8.0 m²) meshed at 5 and 10 cm: the vertex count stands for its area within 5 %
    verts = sphere_mesh_vertices(0.8, voxel)
    area = 4 * np.pi * 0.8**2
    assert len(verts) == pytest.approx(vertices_for_area(area, voxel), rel=0.05)
    # the same physical minimum keeps the sphere at both sizes and drops it just above its area
    lab, ids = np.full(len(verts), PLANT), np.arange(len(verts))
    cfg = ClusteringConfig(vertex_spacing=voxel, min_plant_area=0.9 * area)
    assert len(extract_clusters(verts, lab, ids, cfg)) == 1
    assert extract_clusters(verts, lab, ids, replace(cfg, min_plant_area=1.1 * area)) == []


def test_merge_across_overlapping_keyframes_keeps_ids_stable():
    seg = ObjectSegmenter(ClusteringConfig())
    # keyframe 1: the -y halves of five bushes; keyframe 2: the +x/-y to +y quarter, new vertex ids
    kf1 = stack(line_of_bushes(5, azimuth=(-np.pi, 0.0)), id0=0)
    u1 = seg.process(*kf1, stamp_ns=1)
    assert sorted(o.id for o in u1.updated) == [0, 1, 2, 3, 4] and u1.removed == []
    by_x = {round(float(o.centroid[0])): o.id for o in u1.updated}
    kf2 = stack(line_of_bushes(5, azimuth=(-0.5, 1.5)), id0=10_000)
    u2 = seg.process(*kf2, stamp_ns=2)
    assert len(seg.objects) == 5 and u2.removed == [] and u2.merged == {}
    assert sorted(o.id for o in u2.updated) == [0, 1, 2, 3, 4]
    for o in u2.updated:
        assert by_x[round(float(o.centroid[0]))] == o.id
        assert len(o.vertices) > 600 and o.first_seen_ns == 1 and o.last_seen_ns == 2
    # keyframe 3 sees the rest, re-observing vertices of keyframe 1 (shared ids, moved 1 cm)
    p1, l1, i1 = kf1
    u3 = seg.process(p1[:300] + 0.01, l1[:300], i1[:300], stamp_ns=3)
    assert len(seg.objects) == 5 and u3.removed == []
    assert sum(len(o.vertices) for o in seg.objects) == 5 * 600 + 5 * 600


def test_bridging_cluster_merges_objects_into_oldest_id():
    cfg = ClusteringConfig(cluster_tolerance=0.1, plant_separation=0.0, vertex_spacing=0.05,
                           min_plant_area=10 * 0.0025 / 1.5)
    seg = ObjectSegmenter(cfg)
    hedge = np.stack([np.arange(0, 3, 0.05), np.zeros(60), np.full(60, 0.5)], axis=1)
    left, mid, right = hedge[:20], hedge[20:40], hedge[40:]
    seg.process(*stack([left]), stamp_ns=1)
    seg.process(*stack([right], id0=100), stamp_ns=2)
    assert sorted(o.id for o in seg.objects) == [0, 1]
    u = seg.process(*stack([mid], id0=200), stamp_ns=3)
    assert [o.id for o in u.updated] == [0] and u.removed == [1] and u.merged == {1: 0}
    assert len(seg.objects[0].vertices) == 60
    np.testing.assert_allclose(seg.objects[0].centroid, hedge.mean(axis=0))
    assert seg.objects[0].first_seen_ns == 1


def canopy(x, top, half_width=0.5, n=1500, seed=0, azimuth=(-np.pi, np.pi)):
    """Surface of an ellipsoidal bush canopy standing on the ground, centred at (x, 0)."""
    rng = np.random.default_rng(seed)
    az = rng.uniform(*azimuth, n)
    el = np.arcsin(rng.uniform(-0.2, 1, n))
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    return np.array([x, 0.0, top / 2]) + d * [half_width, 0.4, top / 2]


def hedge(xs, tops, **kw):
    """Touching canopies along the x axis (neighbours overlap by 0.1-0.3 m)."""
    return [canopy(x, t, seed=i, **kw) for i, (x, t) in enumerate(zip(xs, tops, strict=True))]


@pytest.mark.parametrize(
    ("tops", "smoothing"),
    # the 1.2 m bush's top is lower than its 1.5 m neighbour's flank 0.3 m away: a shoulder only the
    # raw height model resolves; with the default smoothing its top must stand out a little more
    [([1.2, 1.5, 1.1], 0.0), ([1.3, 1.5, 1.2], ClusteringConfig().crown_smoothing)],
)
def test_touching_canopies_are_split_at_their_tops(tops, smoothing):
    parts = hedge([0.0, 0.8, 1.7], tops)
    pts, lab, ids = stack(parts)
    cfg = ClusteringConfig(plant_separation=0.35, crown_smoothing=smoothing)
    (cluster,) = extract_clusters(pts, lab, ids, cfg)  # one Euclidean cluster: the canopies touch
    seg = split_plants(cluster.points, cfg)
    assert sorted(np.bincount(seg) > 500) == [True, True, True]
    u = ObjectSegmenter(cfg).process(pts, lab, ids, stamp_ns=1)
    xs = sorted(float(o.position[0]) for o in u.updated)
    np.testing.assert_allclose(xs, [0.0, 0.8, 1.7], atol=0.12)
    # joining parts closer than 0.5 m keeps the three plants 0.8-0.9 m apart (seen twice: a part
    # first seen in a keyframe is joined from the next one on)
    joined = ObjectSegmenter(replace(cfg, min_plant_spacing=0.5))
    joined.process(pts, lab, ids, stamp_ns=1)
    u = joined.process(pts, lab, ids, stamp_ns=2)
    np.testing.assert_allclose(sorted(float(o.position[0]) for o in u.updated), [0.0, 0.8, 1.7], atol=0.12)
    # a lone lumpy canopy is not split; splitting disabled keeps the touching ones together
    assert np.unique(split_plants(parts[1], cfg)).tolist() == [0]
    off = ClusteringConfig(plant_separation=0.0)
    assert len(ObjectSegmenter(off).process(pts, lab, ids, stamp_ns=1).updated) == 1


def lumpy_crowns(draws: int = 10):
    """One 1 m bush with two 10 cm lumps 0.45 m apart, under ``draws`` draws of 5 cm height noise
    (stereo)."""
    base = canopy(0.0, 1.3, half_width=0.5, n=3000, seed=4)
    for seed in range(draws):
        rng = np.random.default_rng(seed)
        p = base + np.c_[np.zeros((len(base), 2)), rng.normal(0, 0.05, len(base))]
        for c in ([0.0, -0.22], [0.0, 0.23]):
            p[:, 2] += 0.1 * np.exp(-((np.linalg.norm(p[:, :2] - c, axis=1) / 0.1) ** 2))
        yield p


def test_a_noisy_lumpy_crown_stays_one_plant():
    # the smoothed height model keeps the lumpy bush whole in every draw, the raw one splits it in some
    parts = {0.0: [], ClusteringConfig().crown_smoothing: []}
    for p in lumpy_crowns():
        for sigma, counts in parts.items():
            counts.append(len(np.unique(split_plants(p, ClusteringConfig(crown_smoothing=sigma)))))
    assert parts[ClusteringConfig().crown_smoothing] == [1] * 10
    assert max(parts[0.0]) > 1


def test_join_close_joins_closest_first_by_weighted_centres():
    # centres at x = 0, 0.3, 0.5 and 2.0: 1 and 2 join first (0.2 apart), then 0 with them (0 to
    # their joint centre 0.4 < 0.6); 3 stays apart. Weights move the joint centre: with item 2 four
    # times item 1's weight the pair's centre is at 0.46, beyond 0.45 from item 0.
    xy = np.array([[0.0, 0.0], [0.3, 0.0], [0.5, 0.0], [2.0, 0.0]])
    ones = np.ones(4)
    np.testing.assert_array_equal(join_close(xy, ones, 0.6), [0, 0, 0, 1])
    np.testing.assert_array_equal(join_close(xy, ones, 0.25), [0, 1, 1, 2])
    np.testing.assert_array_equal(join_close(xy, np.array([1.0, 1.0, 4.0, 1.0]), 0.45), [0, 1, 1, 2])
    np.testing.assert_array_equal(join_close(xy, ones, 0.0), [0, 1, 2, 3])


@pytest.mark.parametrize("spacing", [0.0, 0.5])
def test_hedge_seen_in_sliding_windows_keeps_plant_ids(spacing):
    # the plants as consumers see them (the published updates), with and without joining parts
    # closer than a plant spacing: the next plant first glimpsed at the edge of the view must not
    # take its neighbour's place or id
    xs = [0.0, 0.85, 1.75, 2.6, 3.5, 4.3]
    parts = hedge(xs, [1.2, 1.5, 1.1, 1.4, 1.2, 1.45], azimuth=(-np.pi, 0.0))
    pts, lab, ids = stack(parts)
    seg = ObjectSegmenter(ClusteringConfig(plant_separation=0.35, min_plant_spacing=spacing))
    reported: dict[int, float] = {}
    ids_by_plant: dict[int, int] = {}
    for k, x0 in enumerate(np.arange(-1.0, 4.5, 0.5)):  # a 2 m view advancing 0.5 m per keyframe
        sel = (pts[:, 0] >= x0) & (pts[:, 0] < x0 + 2.0)
        u = seg.process(pts[sel], lab[sel], ids[sel], stamp_ns=k + 1)
        for oid in u.removed:
            del reported[oid]
        reported.update({o.id: float(o.position[0]) for o in u.updated})
        for plant, x in enumerate(xs):
            if (
                parts[plant][:, 0].min() >= x0
                and parts[plant][:, 0].max() < x0 + 2.0
                or plant in ids_by_plant
            ):
                # from the first full view on, one plant within 0.15 m of the plant, always the same id
                (oid,) = [i for i, px in reported.items() if abs(px - x) < 0.15]
                assert ids_by_plant.setdefault(plant, oid) == oid, (k, plant)
    assert len(reported) == 6
    np.testing.assert_allclose(sorted(reported.values()), xs, atol=0.12)
    assert len(ids_by_plant) == 6


def test_parts_of_one_crown_are_reported_as_one_plant():
    # a lumpy bush that the raw height model cuts into parts: with min_plant_spacing they are one
    # plant from the second keyframe on, under the oldest part's id, the others merged into it
    raw = ClusteringConfig(crown_smoothing=0.0, min_plant_spacing=0.0)
    for p in lumpy_crowns():
        if len(np.unique(split_plants(p, raw))) > 1:
            break
    else:
        pytest.fail("no draw that the raw height model splits")
    lab, ids = np.full(len(p), 3), np.arange(len(p))
    apart, joined = ObjectSegmenter(raw), ObjectSegmenter(replace(raw, min_plant_spacing=0.5))
    n = len(apart.process(p, lab, ids, stamp_ns=1).updated)
    assert n > 1 and len(apart.process(p, lab, ids, stamp_ns=2).updated) == n
    first = joined.process(p, lab, ids, stamp_ns=1)
    assert len(first.updated) == n  # parts first seen now stay apart for one keyframe
    second = joined.process(p, lab, ids, stamp_ns=2)
    (plant,) = second.updated
    oldest = min(o.id for o in first.updated)
    assert plant.id == oldest and len(plant.vertices) == len(p)
    assert second.removed == sorted(o.id for o in first.updated if o.id != oldest)
    assert second.merged == dict.fromkeys(second.removed, oldest)
    np.testing.assert_allclose(plant.position[:2], [0.0, 0.0], atol=0.1)
    assert len(joined.process(p, lab, ids, stamp_ns=3).updated) == 1  # and stays one


def test_parts_first_seen_last_are_joined_by_the_next_keyframe_whatever_it_sees():
    # the camera has moved on: the next keyframe sees only another bush 5 m away, yet the crown's
    # parts, kept apart as new in the keyframe that saw them, are joined into one plant by it
    raw = ClusteringConfig(crown_smoothing=0.0, min_plant_spacing=0.5)
    p = next(p for p in lumpy_crowns() if len(np.unique(split_plants(p, raw))) > 1)
    other = canopy(5.0, 1.3, half_width=0.5, n=3000, seed=5)
    seg = ObjectSegmenter(raw)
    first = seg.process(p, np.full(len(p), 3), np.arange(len(p)), stamp_ns=1)
    assert len(first.updated) > 1
    second = seg.process(other, np.full(len(other), 3), len(p) + np.arange(len(other)), stamp_ns=2)
    oldest = min(o.id for o in first.updated)
    crown = [o for o in second.updated if abs(o.position[0]) < 1.0]
    assert [o.id for o in crown] == [oldest] and len(crown[0].vertices) == len(p)
    assert second.removed == sorted(o.id for o in first.updated if o.id != oldest)


def test_relabelled_vertices_leave_their_object():
    seg = ObjectSegmenter(ClusteringConfig(vertex_spacing=0.05, min_plant_area=20 * 0.0025 / 1.5))
    pts, lab, ids = stack(line_of_bushes(2))
    seg.process(pts, lab, ids, stamp_ns=1)
    # all of bush 1 and 100 vertices of bush 0 are now seen as soil
    relabel = np.concatenate([ids[:100], ids[600:]])
    u = seg.process(pts[relabel], np.full(len(relabel), SOIL), relabel, stamp_ns=2)
    assert u.removed == [1] and [o.id for o in u.updated] == [0]
    assert len(seg.objects[0].vertices) == 500 and 1 not in seg.objects


def test_plant_boxes_reach_down_to_the_ground_they_stand_on():
    top = bush((0.0, 0.0, 1.2), radius=0.3, n=600)
    top = top[top[:, 2] > 1.2]  # only the crown is seen, over a nearer planting line
    gx, gy = np.meshgrid(np.arange(-4.0, -2.0, 0.1), np.arange(-1.0, 1.0, 0.1))  # soil 2-4 m away
    soil = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.05)], axis=1)
    pts = np.concatenate([top, soil])
    lab = np.r_[np.full(len(top), PLANT), np.full(len(soil), SOIL)]
    (obj,) = ObjectSegmenter(ClusteringConfig()).process(pts, lab, np.arange(len(pts)), stamp_ns=1).updated
    assert obj.ground_z == pytest.approx(0.05) and obj.bbox_min[2] == pytest.approx(0.05)
    assert obj.position[2] == pytest.approx((0.05 + top[:, 2].max()) / 2)
    # no ground within ground_search_radius: the box is what was seen
    (far,) = (
        ObjectSegmenter(ClusteringConfig(ground_search_radius=1.0))
        .process(pts, lab, np.arange(len(pts)), 1)
        .updated
    )
    assert far.ground_z is None and far.bbox_min[2] == pytest.approx(top[:, 2].min())


def test_vertexset_validation():
    with pytest.raises(ValueError, match="same length"):
        VertexSet([1, 2], np.zeros((3, 3)), [3, 3])
    with pytest.raises(ValueError, match="unique"):
        VertexSet([1, 1], np.zeros((2, 3)), [3, 3])


def test_objects_json_roundtrip_and_bad_input():
    seg = ObjectSegmenter()
    u = seg.process(*stack(line_of_bushes(2)), stamp_ns=12_000_000_345)
    msg = messages.from_update(u, 12_000_000_345)
    text = messages.to_json(msg)
    doc = json.loads(text)
    assert doc["stamp"] == {"sec": 12, "nanosec": 345} and doc["schema"] == "osiris_objects/1"
    assert [o["id"] for o in doc["objects"]] == [0, 1] and doc["objects"][0]["label_name"] == "plant"
    back = messages.from_json(text)
    assert back == msg
    with pytest.raises(ValueError, match="not valid JSON"):
        messages.from_json("{oops")
    bad = dict(doc, objects=[{k: v for k, v in doc["objects"][0].items() if k != "centroid"}])
    with pytest.raises(ValueError, match=r"objects\[0\]: missing fields \['centroid'\]"):
        messages.from_json(json.dumps(bad))
    with pytest.raises(ValueError, match="stamp"):
        messages.from_json(json.dumps({k: v for k, v in doc.items() if k != "stamp"}))
    bad = dict(doc, objects=[dict(doc["objects"][0], bbox_min=[9, 9, 9])])
    with pytest.raises(ValueError, match=r"objects\[0\]: bbox_min \[9.0, 9.0, 9.0\] exceeds bbox_max"):
        messages.from_json(json.dumps(bad))
    bad = dict(doc, objects=[dict(doc["objects"][0], centroid=[0, "x", 1])])
    with pytest.raises(ValueError, match="centroid"):
        messages.from_json(json.dumps(bad))


def test_vertex_spacing_is_the_mapping_voxel_size():
    # the plant areas are converted with the mesh's spacing: the shipped parameters must agree
    import yaml

    from osiris_ros import paths
    from osiris_ros.mapping.tsdf import TsdfConfig

    assert ClusteringConfig().vertex_spacing == TsdfConfig().voxel_size
    doc = yaml.safe_load(paths.config_path("osiris.yaml").read_text())
    clustering = doc["/**/clustering_node"]["ros__parameters"]
    mapping = doc["/**/mapping_node"]["ros__parameters"]
    assert clustering["vertex_spacing"] == mapping["tsdf"]["voxel_size"]
