"""bench/diagnose.py's coverage figures: the atlas's area from its surface grids,
a mesh's area, and the scored matches by coverage."""

import numpy as np
import trimesh

from bench.diagnose import grid_area, mesh_area, print_coverage


def _plane_grids(n_patches: int, resolution: int, side: float) -> np.ndarray:
    """(P, R, R, 3) flat squares of the given side, one above the other."""
    axis = np.linspace(0.0, side, resolution)
    u, v = np.meshgrid(axis, axis, indexing="ij")
    return np.stack([np.stack([u, v, np.full_like(u, p)], axis=-1) for p in range(n_patches)])


def test_grid_area_of_flat_squares_is_their_total_area():
    assert np.isclose(grid_area(_plane_grids(3, 9, 0.5)), 3 * 0.25)


def test_grid_area_of_a_sphere_patch_grid_approaches_its_area_from_below():
    # The upper hemisphere as one grid over (polar angle, azimuth): area 2 pi.
    theta, phi = np.meshgrid(np.linspace(0, np.pi / 2, 60), np.linspace(0, 2 * np.pi, 240),
                             indexing="ij")
    grid = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                     np.cos(theta)], axis=-1)[None]
    area = grid_area(grid)
    assert 0.99 * 2 * np.pi < area < 2 * np.pi


def test_mesh_area_matches_trimesh():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.7)
    assert np.isclose(mesh_area(sphere.vertices, sphere.faces), sphere.area)


def test_coverage_bins_split_the_matches(capsys):
    covered = np.array([0.001, 0.004, 0.007, 0.012, 0.03])
    err = np.array([0.0, 0.0, 0.01, 0.02, 0.2])
    print_coverage(err, covered)
    rows = [line.split() for line in capsys.readouterr().out.splitlines()
            if line[:1].isdigit()]
    assert [row[0] for row in rows] == ["0-5", "5-10", "10-15", "20+"]
    shares = [float(row[1].rstrip("%")) for row in rows]
    assert shares == [40.0, 20.0, 20.0, 20.0]
    assert float(rows[0][2]) == 0.0 and float(rows[-1][2]) == 200.0
