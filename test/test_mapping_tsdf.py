"""Layer 1: semantic TSDF, labelled mesh with stable vertex ids, archive, PLY, places codec.

A small analytic scene (ground plane + a plant sphere) is rendered exactly, so every figure is
checked against the true surface."""

from __future__ import annotations

import json
import tracemalloc

import numpy as np
import open3d as o3d
import pytest

from osiris_ros.mapping.mapper import Mapper, MapperConfig
from osiris_ros.mapping.mesh import Mesh, MeshArchive, SerialIds, edge_keys, edge_of_vertices, merge_meshes
from osiris_ros.mapping.places_msg import (
    MeshLink,
    PlaceRecord,
    PlacesMessage,
    places_from_json,
    places_to_json,
)
from osiris_ros.mapping.tsdf import TsdfConfig, _view_pixels, grow_by_one_voxel
from osiris_ros.semantics import CLASS_COLOURS

SOIL, PLANT = 1, 3
W, H = 160, 120
K = np.array([[80.0, 0.0, 79.5], [0.0, 80.0, 59.5], [0.0, 0.0, 1.0]])
CENTRE, RADIUS = np.array([3.0, 0.0, 0.5]), 0.5
VOXEL = 0.1


def camera_pose(x: float, y: float = 0.0, height: float = 0.7) -> np.ndarray:
    """Left optical frame looking along +x (z forward, x right, y down), pitched 10 deg down."""
    pitch = np.deg2rad(10.0)
    fwd = np.array([np.cos(pitch), 0.0, -np.sin(pitch)])
    right = np.array([0.0, -1.0, 0.0])
    down = np.cross(fwd, right)
    T = np.eye(4)  # noqa: N806
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, down, fwd, (x, y, height)
    return T


def render(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # noqa: N803
    """Exact z-depth and classes of the ground plane z = 0 and the sphere."""
    v, u = np.mgrid[0:H, 0:W]
    rays_c = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    d = rays_c.reshape(-1, 3) @ T[:3, :3].T
    o = T[:3, 3]
    t_ground = np.where(d[:, 2] < -1e-9, -o[2] / np.minimum(d[:, 2], -1e-9), np.inf)
    oc = o - CENTRE
    a = (d * d).sum(1)
    b = 2 * d @ oc
    c = oc @ oc - RADIUS**2
    disc = b * b - 4 * a * c
    t_sphere = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    t_sphere[t_sphere <= 0] = np.inf
    t = np.minimum(t_ground, t_sphere)
    depth = np.where(np.isfinite(t), t, np.nan).reshape(H, W).astype(np.float32)  # z-depth: rays have z=1
    labels = np.where(t_sphere < t_ground, PLANT, SOIL).reshape(H, W).astype(np.uint8)
    return depth, labels


def true_distance(p: np.ndarray) -> np.ndarray:
    return np.minimum(np.abs(p[:, 2]), np.abs(np.linalg.norm(p - CENTRE, axis=1) - RADIUS))


def drive(mapper: Mapper, xs, stamp0: int = 0, y: float = 0.0):
    updates = []
    for k, x in enumerate(xs):
        depth, labels = render(camera_pose(x, y))
        updates.append(mapper.process(depth, labels, K, camera_pose(x, y), stamp0 + k))
    return updates


@pytest.fixture(scope="module")
def mapped() -> tuple[Mapper, list]:
    mapper = Mapper(MapperConfig(tsdf=TsdfConfig(voxel_size=VOXEL, max_depth=6.0)))
    return mapper, drive(mapper, np.linspace(0.0, 1.2, 5))


def test_mesh_lies_on_the_true_surfaces_and_is_labelled(mapped) -> None:
    mapper, _ = mapped
    mesh = mapper.mesh
    assert len(mesh) > 500 and len(mesh.triangles) > 500
    dist = true_distance(mesh.vertices)
    assert np.median(dist) < 0.25 * VOXEL and np.percentile(dist, 95) < VOXEL
    on_sphere = np.abs(np.linalg.norm(mesh.vertices - CENTRE, axis=1) - RADIUS) < 0.5 * VOXEL
    on_ground = (np.abs(mesh.vertices[:, 2]) < 0.5 * VOXEL) & ~on_sphere
    assert np.mean(mesh.labels[on_sphere] == PLANT) > 0.9
    assert np.mean(mesh.labels[on_ground] == SOIL) > 0.95
    # the visible half of the sphere is covered: every true visible point has a plant vertex near it
    plant = mesh.vertices[mesh.labels == PLANT]
    rng = np.random.default_rng(0)
    s = rng.normal(size=(2000, 3))
    s = CENTRE + RADIUS * s / np.linalg.norm(s, axis=1, keepdims=True)
    seen = (s[:, 0] < CENTRE[0] - 0.1) & (s[:, 2] > 0.15)  # the face towards the camera, above ground
    d = np.min(np.linalg.norm(s[seen, None] - plant[None], axis=2), axis=1)
    assert np.mean(d < 1.5 * VOXEL) > 0.9


def test_vertex_ids_are_stable_and_updates_hold_only_changes(mapped) -> None:
    mapper, updates = mapped
    mesh = mapper.mesh
    assert len(np.unique(mesh.ids)) == len(mesh.ids) and mesh.ids.dtype == np.uint32
    # the same place keeps its id: re-deriving ids from the positions gives the same ids
    lower, axis, _ = edge_of_vertices(mesh.vertices, VOXEL)
    np.testing.assert_array_equal(mapper.ids.ids_of(edge_keys(lower, axis)), mesh.ids)
    # a keyframe that sees nothing new changes little (far surfaces may still reach min_weight)
    depth, labels = render(camera_pose(1.2))
    before = mapper.process(depth, labels, K, camera_pose(1.2), 98).mesh.ids
    again = mapper.process(depth, labels, K, camera_pose(1.2), 99)
    assert np.isin(again.vertices.ids, before).sum() < 0.2 * len(before)
    published = np.concatenate([u.vertices.ids for u in updates])
    assert set(mesh.ids.tolist()) <= set(published.tolist())


def test_serial_ids_survive_table_merges() -> None:
    ids = SerialIds(merge_every=5)
    a = ids.ids_of(np.array([10, 3, 7, 3]))
    assert a[1] == a[3] and len(set(a.tolist())) == 3
    b = ids.ids_of(np.arange(100, 120))
    c = ids.ids_of(np.array([7, 10, 3, 105]))
    np.testing.assert_array_equal(c, [a[2], a[0], a[1], b[5]])
    assert len(ids) == 23


def test_serial_ids_spill_and_come_back() -> None:
    ids = SerialIds(group=lambda k: k // 10)
    a = ids.ids_of(np.arange(50))
    assert ids.spill(keep=np.array([0, 1])) == 30 and ids.resident == 20
    b = ids.ids_of(np.array([35, 5, 100]))  # 35 brings group 3 back, 100 is new
    np.testing.assert_array_equal(b, [a[35], a[5], 50])
    assert ids.resident == 31 and len(ids) == 51
    assert ids.spill(keep=np.array([0])) == 0  # not due: RAM holds less than twice the last kept
    np.testing.assert_array_equal(ids.ids_of(np.arange(50)), a)


def test_archive_merges_its_pieces_as_one_merge() -> None:
    rng = np.random.default_rng(0)
    pieces = []
    for k in range(7):  # overlapping pieces: ids 0-29 recur, the newest position wins
        ids = rng.choice(30, 12, replace=False).astype(np.uint32)
        tris = rng.integers(0, 12, (8, 3))
        pieces.append(Mesh(rng.random((12, 3)) + k, tris, rng.integers(0, 8, 12).astype(np.uint8), ids,
                           rng.integers(-5, 5, (12, 3)).astype(np.int32)))
    archive = MeshArchive(merge_every=2)
    for piece in pieces:
        archive.add(piece)
    got, want = archive.mesh(), merge_meshes(pieces)
    assert len(archive) == 7 * 8
    for name in ("vertices", "triangles", "labels", "ids", "blocks"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name))


def test_a_long_drive_keeps_the_archive_on_disk_and_ids_stable(tmp_path) -> None:
    config = MapperConfig(tsdf=TsdfConfig(voxel_size=VOXEL, max_depth=6.0, active_radius=3.0),
                          build_paths=False)
    mapper = Mapper(config)
    drive(mapper, np.arange(0.0, 1.6, 0.4))
    first = dict(zip(edge_keys(*edge_of_vertices(mapper.mesh.vertices, VOXEL)[:2]).tolist(),
                     mapper.mesh.ids.tolist(), strict=True))
    tracemalloc.start()
    drive(mapper, np.arange(1.6, 12.0, 0.4), stamp0=10)
    early = tracemalloc.get_traced_memory()[0], len(mapper.archive)
    drive(mapper, np.arange(12.0, 40.0, 0.4), stamp0=100)
    late = tracemalloc.get_traced_memory()[0], len(mapper.archive)
    tracemalloc.stop()
    full = mapper.full_mesh()
    mesh_bytes = sum(getattr(full, f).nbytes for f in ("vertices", "triangles", "labels", "ids", "blocks"))
    # the archive grew by 28 m of ground; RAM by far less than what that mesh weighs
    assert late[1] > 2 * early[1]
    assert late[0] - early[0] < 0.1 * mesh_bytes * (late[1] - early[1]) / late[1]
    assert mapper.ids.resident < len(mapper.ids) / 3  # most ids (those of archived blocks) left RAM
    # back where the drive began: the same places get the same ids as then (from the spool)
    drive(mapper, np.arange(12.0, 1.0, -0.4), stamp0=300)
    keys = edge_keys(*edge_of_vertices(mapper.mesh.vertices, VOXEL)[:2]).tolist()
    again = [(first[k], i) for k, i in zip(keys, mapper.mesh.ids.tolist(), strict=True) if k in first]
    assert len(again) > 0.2 * len(first) and all(a == b for a, b in again)
    # the PLY holds the whole drive, archived parts included
    ply = o3d.io.read_triangle_mesh(str(mapper.save_mesh(tmp_path / "mesh.ply")))
    full = mapper.full_mesh()
    x = np.asarray(ply.vertices)[:, 0]
    assert len(ply.triangles) == len(full.triangles) > len(mapper.mesh.triangles) + late[1] // 2
    assert x.min() < 1.5 and x.max() > 40.0


@pytest.mark.parametrize("views", [0, 2])
def test_one_bad_keyframe_makes_no_surface(views) -> None:
    mapper = Mapper(MapperConfig(tsdf=TsdfConfig(voxel_size=VOXEL, max_depth=6.0, surface_views=views)))
    drive(mapper, [0.0, 0.2, 0.4])
    before = len(mapper.mesh)
    depth, labels = render(camera_pose(0.4))
    bad = depth.copy()
    bad[40:80, 60:100] = 1.5  # a phantom wall 1.5 m ahead, in one keyframe only
    mapper.process(bad, labels, K, camera_pose(0.4), 10)
    # the phantom (40 x 40 px, about 90 voxels of wall) makes no surface of its own; at most a few
    # vertices move where it meets surface seen before
    assert np.sum(true_distance(mapper.mesh.vertices) > 2 * VOXEL) <= 5, "the phantom made surface"
    # and the next good keyframes keep the map as it was
    drive(mapper, [0.4, 0.6], stamp0=20)
    assert len(mapper.mesh) >= before
    assert np.percentile(true_distance(mapper.mesh.vertices), 95) < VOXEL


def test_class_votes_are_weighted_not_last_write(tmp_path) -> None:
    mapper = Mapper(MapperConfig(tsdf=TsdfConfig(voxel_size=VOXEL, max_depth=6.0)))
    drive(mapper, [0.0, 0.2, 0.4, 0.6, 0.8])
    depth, labels = render(camera_pose(0.8))
    wrong = np.full_like(labels, SOIL)  # a segmenter that misses the plant once
    mapper.process(depth, wrong, K, camera_pose(0.8), 50)
    v = mapper.mesh.vertices
    on_sphere = (np.abs(np.linalg.norm(v - CENTRE, axis=1) - RADIUS) < 0.5 * VOXEL) & (v[:, 2] > 1.5 * VOXEL)
    assert np.mean(mapper.mesh.labels[on_sphere] == PLANT) > 0.95


def test_far_blocks_are_archived_and_the_whole_mesh_saved(tmp_path) -> None:
    config = MapperConfig(tsdf=TsdfConfig(voxel_size=VOXEL, max_depth=6.0, active_radius=3.0))
    mapper = Mapper(config)
    updates = drive(mapper, np.linspace(0.0, 6.0, 13), y=-1.5)  # past the plant
    assert sum(u.archived_blocks for u in updates) > 0 and len(mapper.archive) > 0
    blocks, _ = mapper.tsdf.active_blocks()
    centres = blocks[:, :2] * config.tsdf.block_size + 0.5 * config.tsdf.block_size
    assert np.all(np.linalg.norm(centres - camera_pose(6.0, -1.5)[:2, 3], axis=1) <= 3.0)
    full = mapper.full_mesh()
    assert len(full) > len(mapper.mesh) and len(np.unique(full.ids)) == len(full.ids)
    assert np.percentile(true_distance(full.vertices), 95) < VOXEL
    path = mapper.save_mesh(tmp_path / "mesh.ply")
    ply = o3d.io.read_triangle_mesh(str(path))
    assert len(ply.vertices) == len(full) and len(ply.triangles) == len(full.triangles)
    # each vertex in its class's colour, the one palette every view of the classes draws with
    want = np.array([CLASS_COLOURS[int(k)] for k in full.labels]) / 255.0
    np.testing.assert_allclose(np.asarray(ply.vertex_colors), want, atol=0.5 / 255)
    assert {int(k) for k in full.labels} >= {1, 3}  # soil and plant: two colours at least


def test_bad_inputs_are_named() -> None:
    mapper = Mapper()
    depth, labels = render(camera_pose(0.0))
    with pytest.raises(ValueError, match="same size"):
        mapper.process(depth, labels[:, :-1], K, camera_pose(0.0), 0)
    with pytest.raises(ValueError, match="4x4"):
        mapper.process(depth, labels, K, np.eye(3), 0)
    with pytest.raises(ValueError, match="num_classes"):
        mapper.process(depth, np.full_like(labels, 200), K, camera_pose(0.0), 0)
    with pytest.raises(ValueError, match="voxel_size"):
        TsdfConfig(voxel_size=0.0)


def test_places_codec_round_trip() -> None:
    msg = PlacesMessage(
        1_500_000_007, "odom",
        (PlaceRecord(4, (1.0, 2.0, 0.5), 0.8, 3, MeshLink(17, (1.0, 2.5, 0.4), PLANT)),
         PlaceRecord(9, (2.0, 2.0, 0.5), 1.1, 4)),
        ((4, 9),), (2,), ((4, 5),))
    text = places_to_json(msg)
    assert json.loads(text)["stamp"] == {"sec": 1, "nanosec": 500_000_007}
    assert places_from_json(text) == msg
    with pytest.raises(ValueError, match="removed_edges"):
        places_from_json(json.dumps({**json.loads(text), "removed_edges": [[1]]}))


def _wall_keyframes(distance: float, every: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Two keyframes 0.3 m apart, level, looking along +x at a plant wall ``distance`` m ahead, with
    depth (z-depth, VGA-like 300 px focal) only at every ``every``-th pixel of each row and column, as
    stereo leaves far plants seen through gaps."""
    k = np.array([[300.0, 0.0, 99.5], [0.0, 300.0, 74.5], [0.0, 0.0, 1.0]])
    out = []
    for y in (0.0, 0.3):
        T = np.eye(4)  # noqa: N806
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = (0, -1, 0), (0, 0, -1), (1, 0, 0), (0.0, y, 1.0)
        depth = np.full((150, 200), np.nan, np.float32)
        depth[::every, ::every] = distance
        out.append((depth, np.full((150, 200), PLANT, np.uint8), k, T))
    return out


def _fence_keyframes(distance: float, gap_every: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The two keyframes of :func:`_wall_keyframes`, the wall seen through a fence 2 m away: only every
    ``gap_every``-th pixel column sees the wall, the others the fence (as a far planting line is seen
    through the gaps of the near one)."""
    out = []
    for depth, labels, k, T in _wall_keyframes(distance, 1):  # noqa: N806
        fence = (np.arange(depth.shape[1]) % gap_every) != 0
        depth[:, fence] = 2.0
        labels[:, fence] = SOIL
        out.append((depth, labels, k, T))
    return out


@pytest.mark.parametrize(("fill", "plant_vertices"), [(0.0, 0), (1.0, 600)])
def test_wall_seen_through_a_fence_is_mapped(fill, plant_vertices) -> None:
    """A voxel of the wall whose centre ray meets the fence reads the pixel of its footprint that
    sees the wall (at 5 m the half footprint is 3 px, the gaps 3 px apart); with centre rays only,
    few voxels are seen by both keyframes and hardly any cube is surface."""
    config = TsdfConfig(voxel_size=VOXEL, footprint_fill=fill, surface_views=0)  # centre rays and footprints
    mapper = Mapper(MapperConfig(tsdf=config, build_paths=False))
    for stamp, (depth, labels, k, T) in enumerate(_fence_keyframes(5.0, 3)):  # noqa: N806
        mapper.process(depth, labels, k, T, stamp)
    on_wall = np.abs(mapper.mesh.vertices[:, 0] - 5.0) < VOXEL
    plant = on_wall & (mapper.mesh.labels == PLANT)
    assert plant.sum() >= plant_vertices, f"{plant.sum()} plant vertices on the wall"
    if not fill:
        assert plant.sum() < 30, f"{plant.sum()} plant vertices on the wall"
    assert np.all(mapper.mesh.labels[on_wall] == PLANT)  # the fence's class never reaches the wall
    one = Mapper(MapperConfig(tsdf=config, build_paths=False))  # one keyframe alone: never surface
    one.process(*_fence_keyframes(5.0, 3)[0], 0)
    assert not np.any(np.abs(one.mesh.vertices[:, 0] - 5.0) < VOXEL)


@pytest.mark.parametrize(("distance", "every", "fill", "full_weight_depth", "surface"), [
    (6.5, 1, 0.0, 3.0, False),  # the old weights: 2 x 3/6.5 < min_weight, never surface
    (6.5, 1, 0.0, 6.0, True),  # full weight where stereo's expected error is within the truncation
    (6.5, 3, 0.0, 6.0, False),  # a voxel reading only its centre pixel misses the sparse depth
    (6.5, 3, 1.0, 6.0, True),  # reading its footprint (6.5 m: 2.3 px half-width) finds it
    (2.0, 1, 1.0, 6.0, True),
])
def test_far_sparse_surface_seen_twice_is_mapped(distance, every, fill, full_weight_depth, surface) -> None:
    config = TsdfConfig(voxel_size=VOXEL, footprint_fill=fill, full_weight_depth=full_weight_depth,
                        surface_views=0)  # the voxels' own rays only
    mapper = Mapper(MapperConfig(tsdf=config, build_paths=False))
    for stamp, (depth, labels, k, T) in enumerate(_wall_keyframes(distance, every)):  # noqa: N806
        mapper.process(depth, labels, k, T, stamp)
    on_wall = np.abs(mapper.mesh.vertices[:, 0] - distance) < VOXEL
    plant = on_wall & (mapper.mesh.labels == PLANT)
    assert (plant.sum() > 50) == surface, f"{plant.sum()} plant vertices on the wall"
    assert np.mean(on_wall) > 0.95 if surface else on_wall.sum() == 0
    one = Mapper(MapperConfig(tsdf=config, build_paths=False))  # one keyframe alone: never surface
    one.process(*_wall_keyframes(distance, every)[0], 0)
    assert len(one.mesh) == 0


@pytest.mark.parametrize(("views", "second_every", "surface"), [
    (0, 3, False),  # by centre rays, the second keyframe's scattered depth misses most voxels
    (2, 3, True),  # its depth points fall in every voxel of the wall: two keyframes saw it
    (2, 0, False),  # a second keyframe without depth there: seen once, never surface
])
def test_far_wall_seen_by_the_points_of_two_keyframes_is_mapped(views, second_every, surface) -> None:
    """A wall at 6.5 m seen densely by one keyframe (weight 6 / 6.5 < min_weight) and by depth at
    every third pixel only (2 cm apart on the wall, 10 cm voxels) by the next, footprints not read."""
    config = TsdfConfig(voxel_size=VOXEL, footprint_fill=0.0, surface_views=views)
    mapper = Mapper(MapperConfig(tsdf=config, build_paths=False))
    (first, labels, k, T0), (_, _, _, T1) = _wall_keyframes(6.5, 1)  # noqa: N806
    second = np.full_like(first, np.nan)
    if second_every:
        second[::second_every, ::second_every] = 6.5
    mapper.process(first, labels, k, T0, 0)
    assert len(mapper.mesh) == 0  # one keyframe alone: never surface
    mapper.process(second, labels, k, T1, 1)
    on_wall = np.abs(mapper.mesh.vertices[:, 0] - 6.5) < VOXEL
    if surface:
        assert on_wall.sum() > 500 and np.all(on_wall) and np.all(mapper.mesh.labels == PLANT)
    else:
        assert len(mapper.mesh) == 0, f"{len(mapper.mesh)} vertices"


@pytest.mark.parametrize("shape", [(1, 1, 1), (2, 5, 3), (17, 9, 6)])
def test_growing_by_one_voxel_is_the_3x3x3_binary_dilation(shape) -> None:
    from scipy import ndimage

    rng = np.random.default_rng(sum(shape))
    for density in (0.0, 0.03, 0.3, 1.0):
        mask = rng.random(shape) < density
        mask.flat[0] = density > 0  # a voxel on the corner: nothing wraps around
        want = ndimage.binary_dilation(mask, np.ones((3, 3, 3), bool))
        got = grow_by_one_voxel(mask)
        assert got.dtype == bool and np.array_equal(got, want)
        assert not np.shares_memory(got, mask)


def test_view_pixels_are_a_quarter_voxel_apart_at_most() -> None:
    f = 300.0
    z = np.full((96, 128), 1.0, np.float32)  # near: every 2^k-th pixel with 2^k z / f <= VOXEL / 4
    z[:, 64:] = 8.0  # far: every pixel
    z[::5, :] = 0.0  # no depth: never
    v, u = _view_pixels(z, f * VOXEL)
    near = u < 64
    stride = 4  # 4 x 1 m / 300 px = 1.3 cm <= 2.5 cm < 8 x 1 m / 300 px
    assert np.all(u[near] % stride == 0) and np.all(v[near] % stride == 0)
    rows = np.arange(96)
    assert near.sum() == np.sum((rows % stride == 0) & (rows % 5 != 0)) * 64 // stride
    assert (~near).sum() == np.count_nonzero(z[:, 64:])


def test_window_labels_by_the_region_table_equal_the_hash_lookups(mapped) -> None:
    mapper, _ = mapped
    position = camera_pose(1.2)[:3, 3]
    window = mapper.occupancy_window(position)
    cells = np.argwhere(window.occupied)
    assert len(cells) > 100
    origin = np.rint(window.origin / VOXEL).astype(np.int64)
    by_hash = mapper.tsdf.labels_at(cells + origin)
    np.testing.assert_array_equal(window.labels[tuple(cells.T)], by_hash)
    assert set(np.unique(by_hash)) >= {SOIL, PLANT}
    # cells of blocks that are not allocated read 0, as labels_at does
    outside = np.array([[10**4, 0, 0], [0, 10**3, 5]])
    np.testing.assert_array_equal(mapper.tsdf.region_votes(origin, outside), 0.0)
    np.testing.assert_array_equal(mapper.tsdf.labels_at(outside + origin), [0, 0])


def test_index_in_sorted_matches_a_binary_search() -> None:
    from osiris_ros.mapping.mesh import index_in_sorted

    rng = np.random.default_rng(3)
    for table in (np.unique(rng.integers(1000, 3000, 800)).astype(np.uint32),  # dense: the table
                  np.unique(rng.integers(0, 2**31, 500)).astype(np.uint32)):  # sparse: the search
        ids = rng.choice(table, 2000)
        got = index_in_sorted(table, ids)
        np.testing.assert_array_equal(got, np.searchsorted(table, ids))
        np.testing.assert_array_equal(table[got], ids)


def test_isin_sorted_and_compact_indices_match_numpy() -> None:
    from osiris_ros.mapping.mesh import compact_indices, isin_sorted

    rng = np.random.default_rng(7)
    table = np.unique(rng.integers(-2**40, 2**40, 300))  # packed block keys: sparse, signed
    values = np.concatenate([rng.choice(table, 2000), rng.integers(-2**40, 2**40, 2000)])
    got = isin_sorted(values, table)
    np.testing.assert_array_equal(got, np.isin(values, table))
    assert 2000 <= got.sum() < 2100
    assert not isin_sorted(values, table[:0]).any()
    faces = rng.integers(0, 5000, (3000, 3))
    used, renumbered = compact_indices(faces, 5000)
    want_used, want_faces = np.unique(faces, return_inverse=True)
    np.testing.assert_array_equal(used, want_used)
    np.testing.assert_array_equal(renumbered, want_faces.reshape(faces.shape))
    np.testing.assert_array_equal(used[renumbered], faces)


def test_region_votes_equal_the_hash_lookups(mapped) -> None:
    mapper, _ = mapped
    tsdf = mapper.tsdf
    blocks, _ = tsdf.active_blocks()
    r = tsdf.config.block_resolution
    origin = (blocks.min(axis=0).astype(np.int64) + 1) * r  # cells on both sides of it: negative too
    rng = np.random.default_rng(2)
    voxels = np.concatenate([blocks[rng.choice(len(blocks), 400)].astype(np.int64) * r
                             + rng.integers(0, r, (400, 3)), [[10**4, 0, 0]]])
    _, _, want, found = tsdf.voxel_values(voxels)
    got = tsdf.region_votes(origin, voxels - origin)
    np.testing.assert_array_equal(got, want)
    assert found[:-1].all() and not found[-1] and (got.sum(axis=1) > 0).sum() > 50
    assert ((voxels - origin) < 0).any()


def test_observation_weights_fall_with_depth_and_drop_bad_pixels() -> None:
    from osiris_ros.mapping.tsdf import observation_weights

    c = TsdfConfig()
    depth = np.full((20, 20), 3.0, np.float32)
    depth[:, 10:] = 12.0 * 0.5  # 6 m: still full weight
    depth[0, 0], depth[0, 1], depth[0, 2], depth[0, 3] = np.nan, np.inf, 0.1, 9.0  # unusable
    depth[19, 19] = 7.5
    labels = np.full((20, 20), SOIL, np.uint8)
    w, vote = observation_weights(depth, labels, c)
    assert w.dtype == vote.dtype == np.float32
    np.testing.assert_array_equal(w[0, :4], 0.0)
    assert w[5, 5] == 1.0 and w[5, 15] == 1.0
    assert w[19, 19] == pytest.approx(6.0 / 7.5)
    # the depth jump at column 10 (3 m -> 6 m) down-weights votes within edge_margin_px of it
    assert vote[10, 10 - c.edge_margin_px - 1] == 1.0
    assert vote[10, 10] == pytest.approx(c.edge_vote_weight)
    assert vote[10, 9] == pytest.approx(c.edge_vote_weight)
    w2, _ = observation_weights(depth, labels, TsdfConfig(weight_exponent=2.0))
    assert w2[19, 19] == pytest.approx((6.0 / 7.5) ** 2)
    w0, _ = observation_weights(depth, labels, TsdfConfig(weight_exponent=0.0))
    np.testing.assert_array_equal(w0[0, :4], 0.0)
    assert w0[19, 19] == 1.0


def test_isin_ids_matches_numpy() -> None:
    from osiris_ros.mapping.mesh import isin_ids

    rng = np.random.default_rng(5)
    for hi in (5000, 2**32 - 1):  # a dense span (the table) and a sparse one (np.isin)
        a = rng.integers(0, hi, 3000).astype(np.uint32)
        b = np.concatenate([rng.choice(a, 500), rng.integers(0, hi, 500).astype(np.uint32)])
        np.testing.assert_array_equal(isin_ids(a, b), np.isin(a, b))
        assert isin_ids(a, b).sum() >= 400
    assert isin_ids(np.zeros(0, np.uint32), b).shape == (0,)
    assert not isin_ids(a, np.zeros(0, np.uint32)).any()


def test_window_masks_and_dense_surface_equal_the_dense_floats(mapped) -> None:
    mapper, _ = mapped
    tsdf, c = mapper.tsdf, mapper.tsdf.config
    position = camera_pose(1.2)[:3, 3]
    window = tsdf._window_blocks(position, 8.0)
    origin, t, w = tsdf.dense_region(window.min(axis=0), window.max(axis=0))
    origin_m, observed, occupied, labels = tsdf.window_masks(position, 8.0)
    np.testing.assert_array_equal(origin_m, origin)
    cells = np.argwhere(occupied)
    np.testing.assert_array_equal(labels[tuple(cells.T)], tsdf.labels_at(cells + origin))
    assert not labels[~occupied].any() and set(np.unique(labels[occupied])) >= {SOIL, PLANT}
    np.testing.assert_array_equal(observed, w > 0)
    np.testing.assert_array_equal(occupied, (w > 0) & (w >= c.min_weight) & (np.abs(t) * c.truncation < 0.05))
    assert occupied.sum() > 100 and observed.sum() > 5 * occupied.sum()
    blocks, _ = tsdf.active_blocks()
    lo, hi = blocks.min(axis=0), blocks.max(axis=0)
    origin_s, t_s, valid = tsdf.dense_surface(lo, hi)
    origin_r, t_r, w_r = tsdf.dense_region(lo, hi)
    np.testing.assert_array_equal(origin_s, origin_r)
    np.testing.assert_array_equal(t_s, t_r)
    # surface where the weight is enough, or observed beside a voxel enough keyframes' points fell in
    assert np.all(valid[w_r >= c.min_weight]) and not np.any(valid[w_r == 0])
