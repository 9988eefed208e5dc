"""world.kernel: the compiled loops give the numpy code's bits, for the cast, the coverage and whole runs."""

from __future__ import annotations

import hashlib
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pvfh_swarm.config.record import RunConfig, scenario_of
from pvfh_swarm.world import kernel
from pvfh_swarm.world.coverage import CoverageGrid
from pvfh_swarm.world.geometry import Cast, Geometry

SCENARIOS = ("sim1", "sim2", "sec3")


def test_the_dev_install_built_the_compiled_loops() -> None:
    """Where a C compiler is at hand (CI's machines) the build makes them: a silent fallback would hide a bug."""
    assert kernel.KERNEL is not None, "pvfh_swarm.world._kernel was not built: pip install -e . needs a C compiler"
    assert kernel.ENGINE == "compiled"


def starts(geometry: Geometry, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Free start points, a third of them on a 0.1 m lattice (on polygon edges and vertices, some)."""
    field = geometry.field
    xs: list[float] = []
    ys: list[float] = []
    while len(xs) < n:
        x, y = rng.uniform(0.0, field.width_m), rng.uniform(0.0, field.height_m)
        if rng.random() < 0.33:
            x, y = round(x, 1), round(y, 1)
        if geometry.is_free(x, y):
            xs.append(x)
            ys.append(y)
    return np.array(xs), np.array(ys)


@pytest.mark.parametrize("name", SCENARIOS)
def test_the_cast_is_the_numpy_cast_bit_for_bit(name: str) -> None:
    scen = scenario_of(RunConfig.from_scenario(name))
    compiled = Geometry(scen.field, scen.obstacles, compiled=True)
    plain = Geometry(scen.field, scen.obstacles, compiled=False)
    rng = np.random.default_rng(7)
    for _ in range(400):
        n = int(rng.integers(1, 30))
        x, y = starts(compiled, rng, n)
        heading = rng.uniform(-7.0, 7.0, n)
        heading[rng.random(n) < 0.2] = rng.choice([0.0, np.pi / 2, np.pi, -np.pi / 2])
        dist = rng.choice([0.0, 0.05, 1.0, 3.0, 50.0], n) * rng.uniform(0.0, 1.0, n)
        a, b = compiled.cast(x, y, heading, dist), plain.cast(x, y, heading, dist)
        for name_ in Cast.__slots__:
            assert getattr(a, name_).tobytes() == getattr(b, name_).tobytes(), name_
        ma, mb = compiled.move(x, y, heading, dist), plain.move(x, y, heading, dist)
        assert ma.end_m.tobytes() == mb.end_m.tobytes()
        assert (ma.hits, np.array(ma.contacts).tobytes()) == (mb.hits, np.array(mb.contacts).tobytes())


@pytest.mark.parametrize("name", SCENARIOS)
def test_the_coverage_is_the_numpy_coverage_cell_for_cell(name: str) -> None:
    scen = scenario_of(RunConfig.from_scenario(name))
    field = scen.field
    compiled = CoverageGrid(field, scen.coverage, scen.obstacles, compiled=True)
    plain = CoverageGrid(field, scen.coverage, scen.obstacles, compiled=False)
    rng = np.random.default_rng(11)
    for k in range(600):
        n = int(rng.integers(1, 40))
        x0 = rng.uniform(-2.0, field.width_m + 2.0, n)  # some off the grid
        y0 = rng.uniform(-2.0, field.height_m + 2.0, n)
        length = rng.choice([0.0, 0.3, 3.0, 40.0], n) * rng.uniform(0.0, 1.0, n)  # points, steps, long lines
        heading = rng.uniform(-4.0, 4.0, n)
        if k % 4 == 0:  # on cell edges and centres
            x0, y0 = np.round(x0 / scen.coverage.cell_m * 2) * scen.coverage.cell_m / 2, np.round(y0, 1)
        x1, y1 = x0 + length * np.cos(heading), y0 + length * np.sin(heading)
        compiled.mark_segments(x0, y0, x1, y1)
        plain.mark_segments(x0, y0, x1, y1)
        if k % 20 == 0:
            assert np.array_equal(compiled.covered, plain.covered)
            assert compiled.covered_count == plain.covered_count == int(np.count_nonzero(plain.covered))
            if plain.ratio > 0.8:
                compiled.clear()
                plain.clear()
    assert np.array_equal(compiled.covered, plain.covered)
    assert compiled.covered_count == plain.covered_count


def on_the_boundaries(geometry: Geometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Starts on obstacle edges, vertices and circles, each with the headings along and across its surface."""
    xs: list[float] = []
    ys: list[float] = []
    hs: list[float] = []

    def add(x: float, y: float, *headings: float) -> None:
        if geometry.is_free(x, y):
            for h in headings:
                for near in (h, np.nextafter(h, 10.0), np.nextafter(h, -10.0), h + 1e-9, h - 1e-9):
                    xs.append(x)
                    ys.append(y)
                    hs.append(float(near))

    for (ax, ay), (bx, by), (nx, ny) in zip(
        geometry.edge_start_m[4:], geometry.edge_end_m[4:], geometry.edge_normal[4:], strict=True
    ):
        along = math.atan2(by - ay, bx - ax)
        normal = math.atan2(ny, nx)
        for t in (0.0, 0.25, 0.5, 1.0 - 1e-9, 1.0):
            add(ax + t * (bx - ax), ay + t * (by - ay), along, along + math.pi, normal, normal + math.pi)
    for (cx, cy), r in zip(geometry.circle_centre_m, geometry.circle_radius_m, strict=True):
        for a in np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False):
            x, y = cx + r * math.cos(a), cy + r * math.sin(a)
            add(x, y, a, a + math.pi, a + math.pi / 2, a - math.pi / 2)
    return np.array(xs), np.array(ys), np.array(hs)


def exactly_at_the_hit(s_min: np.ndarray) -> list[np.ndarray]:
    """Distances that end exactly at the first surface, a rounding either side of it, and within the end slack."""
    s = np.where(np.isfinite(s_min), np.maximum(s_min, 0.0), 1.0)
    return [s, np.nextafter(s, np.inf), np.nextafter(s, 0.0), s / (1.0 + 1e-9), s * (1.0 + 1e-9), s * 0.0, -0.0 * s]


@pytest.mark.parametrize("name", SCENARIOS)
def test_the_cast_is_the_numpy_cast_on_the_surfaces_and_at_the_hit(name: str) -> None:
    """Starts on edges, vertices and circles, moving along and across them, as far as the hit and a rounding more."""
    scen = scenario_of(RunConfig.from_scenario(name))
    compiled = Geometry(scen.field, scen.obstacles, compiled=True)
    plain = Geometry(scen.field, scen.obstacles, compiled=False)
    x, y, heading = on_the_boundaries(plain)
    rng = np.random.default_rng(5)
    rx, ry = starts(plain, rng, 200)
    x, y = np.concatenate((x, rx)), np.concatenate((y, ry))
    heading = np.concatenate((heading, rng.uniform(-4.0, 4.0, 200)))
    assert x.shape[0] > 200
    first = plain._paths(x, y, heading, np.full(x.shape[0], 1e6)).s_min.copy()  # the path length to the hit
    for dist in exactly_at_the_hit(first):
        for part in (slice(None), slice(0, 1), slice(3, 40)):  # the batch size moves the product's bits
            args = (x[part], y[part], heading[part], dist[part])
            a, b = compiled.cast(*args), plain.cast(*args)
            for field in Cast.__slots__:
                assert getattr(a, field).tobytes() == getattr(b, field).tobytes(), (field, part)


def test_the_coverage_is_the_numpy_coverage_at_exactly_the_radius() -> None:
    """Segments that end exactly r from cell centres (and a rounding nearer or farther), on two grids."""
    grids = ((), ("coverage.cell_m=0.35", "coverage.radius_m=0.2"), ("coverage.cell_m=0.35", "coverage.radius_m=0.3"))
    for overrides in grids:
        scen = scenario_of(RunConfig.from_scenario("sim2", overrides=overrides))
        cell, r = scen.coverage.cell_m, scen.coverage.radius_m
        centres = (np.arange(int(scen.field.width_m / cell)) + 0.5) * cell
        ends: list[tuple[float, float, float, float]] = []
        for c in centres[::7]:
            d = r / math.sqrt(2.0)
            for dx, dy in ((r, 0.0), (-r, 0.0), (0.0, r), (0.0, -r), (d, d), (-d, -d)):
                for x in (c + dx, np.nextafter(c + dx, np.inf), np.nextafter(c + dx, -np.inf)):
                    for y in (c + dy, np.nextafter(c + dy, np.inf), np.nextafter(c + dy, -np.inf)):
                        ends.append((x, y, x, y))  # a point
                    ends.append((x, c + dy, x + 3.0 * cell, c + dy))  # a step from it
            ends.append((-1.0, c + r, scen.field.width_m + 1.0, c + r))  # a line r above a row of centres
        compiled = CoverageGrid(scen.field, scen.coverage, scen.obstacles, compiled=True)
        plain = CoverageGrid(scen.field, scen.coverage, scen.obstacles, compiled=False)
        for end in ends:  # one at a time: in a batch, another segment would cover the cell at stake
            compiled.clear()
            plain.clear()
            x0, y0, x1, y1 = (np.array([v]) for v in end)
            compiled.mark_segments(x0, y0, x1, y1)
            plain.mark_segments(x0, y0, x1, y1)
            assert np.array_equal(compiled.covered, plain.covered), end
            assert compiled.covered_count == plain.covered_count


def fingerprint(spec: RunConfig) -> str:
    """sha256 of every (key, payload) the run's bus carried, in order, and of its result (timings aside)."""
    from pvfh_swarm.orchestrator.inproc import run_inproc

    digest = hashlib.sha256()

    def write(key: str, payload: bytes, log_time_ns: int) -> None:
        digest.update(key.encode() + b"\0" + payload)

    result = run_inproc(spec, write=write)
    digest.update(repr(result._key()).encode())
    return digest.hexdigest()


RUNS = [("sim2", "pvfh", 10), ("sec3", "vfh", 30), ("sim1", "stress", 1)]


@pytest.mark.parametrize(("name", "policy", "robots"), RUNS)
def test_whole_runs_carry_the_same_bytes_with_either_engine(
    name: str, policy: str, robots: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    spec = RunConfig.from_scenario(name, run_id="k", robots=robots, max_steps=150, policy=policy, seed=3)
    monkeypatch.setattr(kernel, "KERNEL", kernel.load("compiled"))  # whatever PVFH_ENGINE says
    with_compiled = fingerprint(spec)
    monkeypatch.setattr(kernel, "KERNEL", None)
    assert with_compiled == fingerprint(spec)


def test_an_empty_engine_choice_is_the_default(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(kernel.ENGINE_ENV, "")
    assert kernel.load() is kernel.load("auto") is not None


def test_an_unknown_engine_choice_is_refused_in_one_line() -> None:
    env = {**os.environ, kernel.ENGINE_ENV: "fast"}
    done = subprocess.run(
        [sys.executable, "-c", "import pvfh_swarm.world.engine"], env=env, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2
    assert done.stderr.strip() == "pvfh-swarm: PVFH_ENGINE='fast': expected one of auto, numpy, compiled"


def test_asking_for_the_compiled_loops_where_they_are_not_built_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    import pvfh_swarm.world

    monkeypatch.delattr(pvfh_swarm.world, "_kernel", raising=False)
    monkeypatch.setitem(sys.modules, "pvfh_swarm.world._kernel", None)  # an import of it now raises ImportError
    with pytest.raises(ImportError, match=r"PVFH_ENGINE=compiled: pvfh_swarm\.world\._kernel was not built"):
        kernel.load("compiled")
    assert kernel.load("auto") is None
    assert kernel.load("numpy") is None


def test_the_loops_refuse_arrays_of_the_wrong_size() -> None:
    loops = kernel.load("compiled")
    assert loops is not None
    n, ns = 3, 5
    forms, feat, dist = np.zeros((13, ns, n)), np.zeros((9, n)), np.zeros(n)
    outs = (np.zeros((ns, n)), np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.bool_), np.zeros((2, n)))
    loops.paths(forms, feat, dist, ns, 4, 0.1, *outs)
    with pytest.raises(ValueError, match="forms: 195 items"):
        loops.paths(np.zeros((13, ns - 1, n)), feat, dist, ns, 4, 0.1, *outs)
    with pytest.raises(ValueError, match="n_edges"):
        loops.paths(forms, feat, dist, ns, ns + 1, 0.1, *outs)
    with pytest.raises(ValueError, match="end: 6 items"):
        loops.paths(forms, feat, dist, ns, 4, 0.1, *outs[:4], np.zeros(2 * n - 1))
    with pytest.raises(ValueError, match="not C-contiguous"):
        loops.paths(forms[:, :, :2], feat, dist, ns, 4, 0.1, *outs)
    with pytest.raises(BufferError):  # a read-only output
        loops.paths(forms, feat, dist, ns, 4, 0.1, *outs[:4], bytes(16 * n))
    grid = np.ones(16, dtype=np.bool_)
    centre = (np.arange(4) + 0.5) * 1.0
    seg = np.array([0.5])
    assert loops.cover(grid, 4, 4, 4, centre, seg, seg, seg, seg, 1.0, 0.0, 0.0) == 1
    with pytest.raises(ValueError, match="y1: 1 items"):
        loops.cover(grid, 4, 4, 4, centre, seg, seg, seg, np.zeros(2), 1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="nx"):
        loops.cover(grid, 4, 5, 4, centre, seg, seg, seg, seg, 1.0, 0.0, 0.0)


HOSTILE_SIZES = """
import numpy as np
from pvfh_swarm.world import _kernel as K
k, n = 5, 1
outs = (np.zeros((k, n)), np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.bool_), np.zeros((2, n)))
grid, centre, seg = np.ones(16, dtype=np.bool_), (np.arange(4) + 0.5) * 1.0, np.array([2.5])
calls = [
    lambda: K.paths(np.zeros((13, k, n)), np.zeros((9, n)), np.zeros(n), 2**61 + k, 0, 0.05, *outs),  # 13 ns n wraps
    lambda: K.paths(np.zeros((13, 0, n)), np.zeros((9, n)), np.ones(n), 0, 0, 0.05, np.zeros((0, n)), *outs[1:]),
    lambda: K.paths(np.zeros((13, k, n)), np.zeros((9, n)), np.zeros(n, np.int64), k, 0, 0.05, *outs),
    lambda: K.cover(grid, 2**61 + 4, 4, 4, centre, seg, seg, seg, seg, 1.0, 0.5, 0.25),  # side * side wraps
    lambda: K.cover(grid.view(np.uint8), 4, 4, 4, centre, seg, seg, seg, seg, 1.0, 0.5, 0.25),
    lambda: K.cover(grid, 4, 4, 4, centre, np.array([2], np.int64), seg, seg, seg, 1.0, 0.5, 0.25),
    lambda: K.cover(grid, 4, 4, 4, centre, np.array([np.nan]), seg, seg, seg, 1.0, 0.5, 0.25),
]
for call in calls:
    try:
        call()
    except ValueError as exc:
        print("refused:", exc)
    else:
        print("accepted")
"""


def test_sizes_that_overflow_and_arrays_of_another_kind_are_refused_not_read() -> None:
    """Found by a review: 2**61 surfaces wrapped the size checks (a segfault); ints were read as doubles."""
    done = subprocess.run([sys.executable, "-c", HOSTILE_SIZES], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.splitlines()
    assert len(lines) == 7 and all(line.startswith("refused: ") for line in lines), done.stdout
    assert "dist: an array of float64 expected" in lines[2] and "open: an array of bool expected" in lines[4]
    assert "not a number" in lines[6]


def test_a_scalar_distance_is_every_robots_distance_either_way() -> None:
    scen = scenario_of(RunConfig.from_scenario("sim2"))
    x, y, h = np.array([5.0, 9.0]), np.array([4.0, 9.0]), np.array([0.3, 2.0])
    a = Geometry(scen.field, scen.obstacles, compiled=True).cast(x, y, h, 2.0)  # type: ignore[arg-type]
    b = Geometry(scen.field, scen.obstacles, compiled=False).cast(x, y, h, 2.0)  # type: ignore[arg-type]
    assert a.end_x_m.tobytes() == b.end_x_m.tobytes() and a.end_y_m.tobytes() == b.end_y_m.tobytes()


WITHOUT_A_COMPILER = """
import sys, sysconfig
sys.path[:0] = [sys.argv[1], sysconfig.get_paths()["purelib"]]  # the wheel's files, then the venv's dependencies
from pvfh_swarm.world import kernel
from pvfh_swarm.config.record import RunConfig
from pvfh_swarm.orchestrator.inproc import run_inproc
assert kernel.__file__.startswith(sys.argv[1]), kernel.__file__
result = run_inproc(RunConfig.from_scenario("sim1", run_id="nocc", max_steps=30, seed=2))
print(kernel.ENGINE, result.steps_run, result.failed)
"""


@pytest.mark.timeout(300)
def test_without_a_c_compiler_the_build_goes_on_and_the_world_runs_numpy(tmp_path: Path) -> None:
    """setup.py's promise: the extension is optional. CC=/bin/false makes every compile fail."""
    import zipfile

    root = Path(__file__).resolve().parents[1]
    tree = tmp_path / "src"
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True, check=True).stdout
    for name in listed.decode().split("\0"):
        if name and (root / name).is_file():
            (tree / name).parent.mkdir(parents=True, exist_ok=True)
            (tree / name).write_bytes((root / name).read_bytes())
    argv = [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(tmp_path), "."]
    built = subprocess.run(argv, cwd=tree, env={**os.environ, "CC": "/bin/false"}, capture_output=True, timeout=240)
    assert built.returncode == 0, built.stderr[-2000:]
    (wheel,) = tmp_path.glob("*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "pvfh_swarm/world/kernel.py" in names and not [n for n in names if n.endswith(".so")]
    zipfile.ZipFile(wheel).extractall(tmp_path / "site")
    env = {k: v for k, v in os.environ.items() if k != kernel.ENGINE_ENV}
    argv = [sys.executable, "-S", "-c", WITHOUT_A_COMPILER, str(tmp_path / "site")]  # -S: no editable finder
    ran = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=120)
    assert ran.returncode == 0, ran.stderr[-2000:]
    assert ran.stdout.split() == ["numpy", "30", "None"], ran.stdout
