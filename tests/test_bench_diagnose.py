"""bench/diagnose.py's coverage figures: the scored matches by how far each
vertex lies from the nearest predicted point."""

import numpy as np

from bench.diagnose import print_coverage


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
