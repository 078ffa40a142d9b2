"""SynthTown's static world and its movers.

A grid of streets (car lanes, bike lanes, curbs, pedestrian lanes, junction squares) lined with
buildings whose few facade styles repeat along every street (the street-view confusion that
defeats image-only localization), glass windows, trees, light/tele poles, traffic lights and
signs, fences, billboards, temporary buildings, cones and stacks. Movers (cars, trucks, buses,
cyclists, pedestrians, parked cars) differ per round and move within it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..labels import DEFAULT_TABLE
from .mesh import ASPHALT, FACADE, FOLIAGE, GLASS, PAINT, PAVING, PLAIN, Mesh, blob, box, cylinder, quad, yaw_matrix

ID = {c.name: c.id for c in DEFAULT_TABLE.classes}
CAR_HALF, BIKE_HALF, CURB_HALF, ROAD_HALF = 3.5, 5.0, 5.3, 8.0   # lateral band edges from the centre line (m)
LANE_OFFSET = 1.75          # centre of a car lane from the road centre line
KERB_HEIGHT = 0.15
FACADE_STYLES = (  # colour, window pitch (u, z), window size (u, z)
    ((0.62, 0.52, 0.42), (3.0, 3.2), (1.6, 1.7)),
    ((0.70, 0.70, 0.68), (2.4, 3.0), (1.5, 2.0)),
    ((0.45, 0.30, 0.25), (3.6, 3.4), (2.2, 1.6)),
)


@dataclass(frozen=True)
class Segment:
    """A straight road between two grid nodes: origin, unit direction, length."""

    a: tuple[float, float]
    b: tuple[float, float]

    @property
    def origin(self) -> np.ndarray:
        return np.array([*self.a, 0.0])

    @property
    def direction(self) -> np.ndarray:
        d = np.array([self.b[0] - self.a[0], self.b[1] - self.a[1], 0.0])
        return d / np.linalg.norm(d)

    @property
    def length(self) -> float:
        return float(np.hypot(self.b[0] - self.a[0], self.b[1] - self.a[1]))

    @property
    def yaw(self) -> float:
        d = self.direction
        return float(np.arctan2(d[1], d[0]))

    def to_world(self, u, v, z=0.0) -> np.ndarray:
        """Segment-local (u along, v to the left, z up) -> map coordinates."""
        d = self.direction
        n = np.array([-d[1], d[0], 0.0])
        return self.origin + np.multiply.outer(u, d) + np.multiply.outer(v, n) + np.multiply.outer(z, [0, 0, 1.0])


@dataclass(frozen=True)
class TownLayout:
    blocks: tuple[int, int] = (2, 2)
    block_size: tuple[float, float] = (90.0, 70.0)

    def nodes(self) -> np.ndarray:
        (nx, ny), (bx, by) = self.blocks, self.block_size
        return np.array([(i * bx, j * by) for j in range(ny + 1) for i in range(nx + 1)], np.float64)

    def segments(self) -> list[Segment]:
        """Grid streets, then dead-end stubs leading out of the town so the view never ends in a field."""
        (nx, ny), (bx, by) = self.blocks, self.block_size
        out = [Segment((i * bx, j * by), ((i + 1) * bx, j * by)) for j in range(ny + 1) for i in range(nx)]
        out += [Segment((i * bx, j * by), (i * bx, (j + 1) * by)) for i in range(nx + 1) for j in range(ny)]
        stub = 0.8 * min(bx, by)
        for i in range(nx + 1):
            out += [Segment((i * bx, 0.0), (i * bx, -stub)), Segment((i * bx, ny * by), (i * bx, ny * by + stub))]
        for j in range(ny + 1):
            out += [Segment((0.0, j * by), (-stub, j * by)), Segment((nx * bx, j * by), (nx * bx + stub, j * by))]
        return out

    @property
    def extent(self) -> tuple[float, float]:
        return self.blocks[0] * self.block_size[0], self.blocks[1] * self.block_size[1]


def _local(seg: Segment, mesh: Mesh, u: float, v: float) -> Mesh:
    """Place a mesh built around the local origin at (u, v) of a segment, turned with it."""
    return mesh.transformed(yaw_matrix(seg.yaw), seg.to_world(u, v))


def _band(seg: Segment, u0: float, u1: float, v0: float, v1: float, z: float, label: str, color, pattern) -> Mesh:
    o = seg.to_world(u0, v0, z)
    return quad(o, seg.to_world(u1, v0, z) - o, seg.to_world(u0, v1, z) - o, ID[label], color, pattern)


def road_surface(seg: Segment) -> list[Mesh]:
    """Lanes, curbs and sidewalks between the junction squares, plus lane paint."""
    u0, u1 = ROAD_HALF, seg.length - ROAD_HALF
    out = []
    for s in (1, -1):
        out.append(_band(seg, u0, u1, *sorted((0.0, s * CAR_HALF)), 0.0, "car-lane", (0.33, 0.33, 0.35), ASPHALT))
        out.append(_band(seg, u0, u1, *sorted((s * CAR_HALF, s * BIKE_HALF)), 0.0, "bike-lane", (0.55, 0.30, 0.28),
                         ASPHALT))
        out.append(_band(seg, u0, u1, *sorted((s * CURB_HALF, s * ROAD_HALF)), KERB_HEIGHT, "ped-lane",
                         (0.62, 0.60, 0.56), PAVING))
        curb = box((0, 0, 0), (u1 - u0, CURB_HALF - BIKE_HALF, KERB_HEIGHT), ID["curb"], (0.75, 0.75, 0.72))
        out.append(_local(seg, curb, (u0 + u1) / 2, s * (BIKE_HALF + CURB_HALF) / 2).transformed(
            np.eye(3), [0, 0, KERB_HEIGHT / 2]))
        out.append(_band(seg, u0, u1, *sorted((s * (CAR_HALF - 0.15), s * CAR_HALF)), 0.004, "car-lane",
                         (0.9, 0.9, 0.88), PAINT))
    for u in np.arange(u0 + 1.0, u1 - 3.0, 9.0):   # dashed centre line
        out.append(_band(seg, u, u + 3.0, -0.07, 0.07, 0.004, "car-lane", (0.92, 0.92, 0.9), PAINT))
    return out


def junction(node) -> Mesh:
    x, y = node
    return quad((x - ROAD_HALF, y - ROAD_HALF, 0.0), (2 * ROAD_HALF, 0, 0), (0, 2 * ROAD_HALF, 0), ID["car-lane"],
                (0.33, 0.33, 0.35), ASPHALT)


def building(width: float, depth: float, height: float, style: int) -> Mesh:
    """A block whose street face (local -y side, facing the road) carries a window grid of glass."""
    color, (pu, pz), (wu, wz) = FACADE_STYLES[style]
    parts = [box((0, depth / 2, height / 2), (width, depth, height), ID["building"], color, FACADE)]
    n_u = int((width - 1.0) // pu)
    n_z = int((height - 1.5) // pz)
    for i in range(n_u):
        for k in range(n_z):
            u = -n_u * pu / 2 + (i + 0.5) * pu - wu / 2
            z = 1.2 + k * pz
            parts.append(quad((u, -0.02, z), (wu, 0, 0), (0, 0, wz), ID["building"], (0.25, 0.32, 0.38), GLASS))
    return Mesh.concat(parts)


def light_pole() -> Mesh:
    grey = (0.5, 0.5, 0.52)
    return Mesh.concat([cylinder((0, 0, 0), 0.12, 8.0, ID["light-pole"], grey, top_radius=0.08),
                        box((0, -0.8, 7.9), (0.15, 1.6, 0.12), ID["light-pole"], grey)])


def tree(rng: np.random.Generator) -> Mesh:
    h = rng.uniform(2.5, 3.5)
    r = rng.uniform(1.6, 2.4)
    return Mesh.concat([cylinder((0, 0, 0), 0.15, h, ID["plants"], (0.35, 0.25, 0.15)),
                        blob((0, 0, h + r * 0.8), (r, r, r * 0.9), ID["plants"], (0.22, 0.42, 0.16), FOLIAGE)])


def traffic_sign() -> Mesh:
    return Mesh.concat([cylinder((0, 0, 0), 0.04, 2.4, ID["light-pole"], (0.6, 0.6, 0.6), segments=6),
                        box((0, 0, 2.6), (0.7, 0.05, 0.7), ID["traffic-sign"], (0.1, 0.3, 0.8))])


def traffic_light() -> Mesh:
    return Mesh.concat([cylinder((0, 0, 0), 0.1, 4.6, ID["light-pole"], (0.3, 0.3, 0.3)),
                        box((0, -1.2, 4.4), (0.1, 2.4, 0.1), ID["light-pole"], (0.3, 0.3, 0.3)),
                        box((0, -2.2, 3.9), (0.35, 0.35, 1.0), ID["traffic-light"], (0.1, 0.1, 0.1))])


def billboard() -> Mesh:
    post = (0.4, 0.4, 0.42)
    return Mesh.concat([cylinder((-2.0, 0, 0), 0.15, 3.0, ID["billboard"], post),
                        cylinder((2.0, 0, 0), 0.15, 3.0, ID["billboard"], post),
                        box((0, 0, 4.5), (6.0, 0.2, 3.0), ID["billboard"], (0.85, 0.75, 0.2))])


def street_side(seg: Segment, side: int, rng: np.random.Generator) -> list[Mesh]:
    """Buildings and street furniture along one side (+1 left, -1 right) of a segment."""
    out = []
    face_yaw = 0.0 if side > 0 else np.pi   # buildings are modelled facing local -y, i.e. the road
    u0, u1 = ROAD_HALF + 3.0, seg.length - ROAD_HALF - 3.0
    u = u0
    while u < u1 - 8.0:
        width = min(rng.uniform(10.0, 26.0), u1 - u)
        r = rng.random()
        if r < 0.8:
            b = building(width, rng.uniform(9.0, 15.0), rng.uniform(8.0, 24.0), int(rng.integers(3)))
            out.append(_local(seg, b.transformed(yaw_matrix(face_yaw), [0, 0, 0]), u + width / 2,
                              side * (ROAD_HALF + 1.5)))
        elif r < 0.9:
            tb = box((0, 1.3, 1.3), (4.0, 2.6, 2.6), ID["temp-building"], (0.8, 0.82, 0.85), PLAIN)
            out.append(_local(seg, tb.transformed(yaw_matrix(face_yaw), [0, 0, 0]), u + width / 2,
                              side * (ROAD_HALF + 1.5)))
        else:
            out.append(_local(seg, billboard().transformed(yaw_matrix(face_yaw), [0, 0, 0]), u + width / 2,
                              side * (ROAD_HALF + 3.0)))
        u += width + rng.uniform(2.0, 8.0)
    for k, u in enumerate(np.arange(u0, u1, 12.5)):
        if k % 2 == 0:
            out.append(_local(seg, light_pole().transformed(yaw_matrix(face_yaw), [0, 0, 0]), u,
                              side * (CURB_HALF + 0.4)))
        else:
            out.append(_local(seg, tree(rng), u, side * (ROAD_HALF - 1.2)))
    for u in np.arange(u0 + 6.0, u1, 40.0):
        if rng.random() < 0.6:
            out.append(_local(seg, traffic_sign(), u + rng.uniform(-3, 3), side * (CURB_HALF + 0.3)))
    if rng.random() < 0.35:
        for u in np.arange(u0, u1, 35.0):
            out.append(_local(seg, cylinder((0, 0, 0), 0.13, 9.0, ID["tele-pole"], (0.4, 0.3, 0.2)), u + 4.0,
                              side * (ROAD_HALF + 0.6)))
    if rng.random() < 0.3:
        fence = box((0, 0, 0.55), (u1 - u0, 0.06, 1.1), ID["traffic-fence"], (0.7, 0.7, 0.7))
        out.append(_local(seg, fence, (u0 + u1) / 2, side * (ROAD_HALF + 0.2)))
    if rng.random() < 0.25:
        start = rng.uniform(u0, max(u0, u1 - 20))
        for i in range(5):
            cone = cylinder((0, 0, 0), 0.18, 0.7, ID["traffic-cone"], (0.95, 0.45, 0.05), segments=8, top_radius=0.02)
            out.append(_local(seg, cone, start + 2.0 * i, side * (BIKE_HALF - 0.6)))
        stack = box((0, 0, 0.4), (1.2, 0.5, 0.8), ID["traffic-stack"], (0.9, 0.9, 0.9))
        out.append(_local(seg, stack, start + 11.0, side * (BIKE_HALF - 0.6)))
    return out


SIDE_DEPTH = ROAD_HALF + 1.5 + 15.0 + 1.0      # metres from a street's centre line that its side's objects reach
GROUND_SQUARE = 50.0                           # metres: a region's ground is drawn in squares of this grid


def static_world(layout: TownLayout, seed: int, region: tuple[float, float, float, float] | None = None) -> Mesh:
    """The whole static town as one mesh (deterministic for a seed); with a region (x0, y0, x1, y1), only the
    junctions and streets reaching into it, each drawn from its own generator so a region is the same wherever
    it is cut from (a city's tiles are made apart: synth/city.py). The whole town's draws are one sequence."""
    shared = np.random.default_rng(seed)

    def rng_of(kind: int, k: int) -> np.random.Generator:
        return shared if region is None else np.random.default_rng([seed, kind, k])

    def reaches(lo, hi) -> bool:
        return region is None or (lo[0] <= region[2] and hi[0] >= region[0] and lo[1] <= region[3]
                                  and hi[1] >= region[1])

    w, h = layout.extent
    m = 0.8 * min(layout.block_size) + 60.0
    if region is None:
        grounds = [(-m, -m, w + m, h + m)]
    else:   # squares of one fixed grid: a ray meets the same triangle whatever the region
        lo = np.floor((np.maximum(region[:2], -m)) / GROUND_SQUARE).astype(int)
        hi = np.ceil((np.minimum(region[2:], [w + m, h + m])) / GROUND_SQUARE).astype(int)
        grounds = [(i * GROUND_SQUARE, j * GROUND_SQUARE, (i + 1) * GROUND_SQUARE, (j + 1) * GROUND_SQUARE)
                   for i in range(lo[0], hi[0]) for j in range(lo[1], hi[1])]
    parts = [quad((x0, y0, -0.03), (x1 - x0, 0, 0), (0, y1 - y0, 0), ID["plants"], (0.30, 0.45, 0.20), FOLIAGE)
             for x0, y0, x1, y1 in grounds]
    for k, node in enumerate(layout.nodes()):
        rng = rng_of(0, k)
        if not reaches(node - SIDE_DEPTH, node + SIDE_DEPTH):
            continue
        parts.append(junction(node))
        if rng.random() < 0.9:
            for k in range(4):
                yaw = k * np.pi / 2
                corner = node + yaw_matrix(yaw)[:2, :2] @ np.array([CURB_HALF + 0.5, CURB_HALF + 0.5])
                tl = traffic_light().transformed(yaw_matrix(yaw + np.pi / 4), [*corner, 0.0])
                parts.append(tl)
        if rng.random() < 0.2:
            parts.append(box((node[0] + ROAD_HALF + 2, node[1] + ROAD_HALF + 2, 1.25), (1.5, 1.5, 2.5),
                             ID["security-stand"], (0.2, 0.3, 0.5)))
    for k, seg in enumerate(layout.segments()):
        rng = rng_of(1, k)
        ends = np.array([seg.a, seg.b])
        if not reaches(ends.min(axis=0) - SIDE_DEPTH, ends.max(axis=0) + SIDE_DEPTH):
            continue
        parts += road_surface(seg)
        for side in (1, -1):
            parts += street_side(seg, side, rng)
    return Mesh.concat(parts)


# --- movers -------------------------------------------------------------------------------

def _car(color) -> Mesh:
    return Mesh.concat([box((0, 0, 0.75), (4.4, 1.8, 0.9), ID["car"], color),
                        box((-0.3, 0, 1.5), (2.2, 1.6, 0.6), ID["car"], (0.15, 0.18, 0.2))])


def mover_template(kind: str, rng: np.random.Generator) -> Mesh:
    color = rng.uniform(0.1, 0.9, 3)
    if kind == "car":
        return _car(color)
    if kind == "truck":
        return Mesh.concat([box((0, 0, 1.8), (7.0, 2.4, 3.0), ID["truck"], color),
                            box((4.1, 0, 1.3), (1.6, 2.3, 2.2), ID["truck"], (0.8, 0.8, 0.8))])
    if kind == "bus":
        return box((0, 0, 1.85), (11.0, 2.5, 3.1), ID["bus"], color)
    if kind == "cyclist":
        return Mesh.concat([box((0, 0, 0.5), (1.7, 0.3, 0.8), ID["bicycle"], (0.1, 0.1, 0.1)),
                            box((0, 0, 1.3), (0.45, 0.5, 0.8), ID["rider"], color),
                            blob((0.05, 0, 1.85), (0.13, 0.13, 0.15), ID["rider"], (0.8, 0.65, 0.5))])
    if kind == "pedestrian":
        return Mesh.concat([box((0, 0, 0.78), (0.35, 0.5, 1.56), ID["person"], color),
                            blob((0, 0, 1.7), (0.12, 0.12, 0.14), ID["person"], (0.8, 0.65, 0.5))])
    raise ValueError(f"unknown mover kind {kind!r}")


@dataclass(eq=False)
class Mover:
    mesh: Mesh          # modelled facing +x, standing on z = 0
    segment: Segment
    lateral: float      # v offset on the segment (m)
    heading: int        # +1 along the segment direction, -1 against it
    speed: float        # m/s; 0 for parked
    start: float        # u at t = 0

    def mesh_at(self, t: float) -> Mesh:
        span = self.segment.length - 2 * ROAD_HALF
        u = ROAD_HALF + (self.start + self.heading * self.speed * t) % span
        yaw = self.segment.yaw + (0.0 if self.heading > 0 else np.pi)
        z = KERB_HEIGHT if abs(self.lateral) > CURB_HALF else 0.0
        return self.mesh.transformed(yaw_matrix(yaw), self.segment.to_world(u, self.lateral, z))


@dataclass(frozen=True)
class MoverCounts:
    vehicles: int = 20
    parked: int = 16
    cyclists: int = 8
    pedestrians: int = 30


def movers_for_round(layout: TownLayout, counts: MoverCounts, seed: int,
                     ego_lanes: set[tuple[int, int]]) -> list[Mover]:
    """A round's movers. Vehicles keep off the lanes the ego vehicle drives (segment, side)."""
    rng = np.random.default_rng(seed)
    segs = layout.segments()
    out = []

    def pick(kind, lateral_of_side, speed, avoid_ego=False, weave=0.0):
        for _ in range(100):
            i = int(rng.integers(len(segs)))
            side = int(rng.choice([1, -1]))
            if not (avoid_ego and (i, side) in ego_lanes):
                break
        heading = -side   # right-hand traffic: the lane right of the direction of travel
        # Without the weave every vehicle in a lane would share the same side planes, which
        # Eq. 1 would then see as consistent between rounds.
        lateral = side * lateral_of_side + float(rng.uniform(-weave, weave))
        out.append(Mover(mover_template(kind, rng), segs[i], lateral, heading, speed,
                         float(rng.uniform(0, segs[i].length))))

    for _ in range(counts.vehicles):
        kind = str(rng.choice(["car", "car", "car", "truck", "bus"]))
        pick(kind, LANE_OFFSET, float(rng.uniform(5.0, 11.0)), avoid_ego=True, weave=0.35)
    for _ in range(counts.parked):
        pick("car", BIKE_HALF - 0.9, 0.0, weave=0.2)
    for _ in range(counts.cyclists):
        pick("cyclist", (CAR_HALF + BIKE_HALF) / 2, float(rng.uniform(3.0, 6.0)))
    for _ in range(counts.pedestrians):
        pick("pedestrian", float(rng.uniform(CURB_HALF + 0.6, ROAD_HALF - 0.4)), float(rng.uniform(0.8, 1.6)))
    return out


def movers_mesh(movers: list[Mover], t: float) -> Mesh:
    return Mesh.concat([m.mesh_at(t) for m in movers])
