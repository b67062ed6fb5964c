"""Readings of 20 static nodes for ``fieldsense fit`` (docs/learning.md, issue 13 item 2).

Run: ``.venv/bin/python benchmarks/fit_static_example.py DIR``, then
``fieldsense fit --readings DIR/readings.csv --nodes DIR/nodes.csv --out DIR/model.toml``.
Twenty nadir infrared nodes at 1.8 m on a 5 x 4 lattice (0.8 m by 1.0 m apart) over a field
of the default statistics (Gaussian, sill 36 degC^2, range 0.646 m, mean 30 degC), drawn
exactly at the nodes' footprints (Eq. 7) with seed 11, each read 100 times at 31 Hz with
noise 0.5 degC.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from fieldsense.config import Config
from fieldsense.geometry.poses import Poses
from fieldsense.gp.dense import footprint_covariance
from fieldsense.gp.prior import model_from_config, sensor_from_config
from fieldsense.io.readings import ReadingsTable, write_readings
from fieldsense.io.tables import write_nodes


def main() -> None:
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    cfg = Config()
    gx, gy = np.meshgrid(np.linspace(0.4, 3.6, 5), np.linspace(0.5, 3.5, 4))
    poses = Poses.nadir(np.column_stack([gx.ravel(), gy.ravel()]), 1.8)
    ids = [f"n{i}" for i in range(20)]
    write_nodes(out / "nodes.csv", ids, poses)
    fp = sensor_from_config(cfg).footprint(poses)
    cov = footprint_covariance(model_from_config(cfg), fp, fp)
    rng = np.random.default_rng(11)
    node = cfg.field.mean + np.linalg.cholesky(cov + 1e-9 * np.eye(20)) @ rng.standard_normal(20)
    reps = 100
    values = np.repeat(node, reps) + cfg.sensor.noise_std * rng.standard_normal(20 * reps)
    t = np.tile(np.arange(reps) / cfg.sensor.rate_hz, 20)
    table = ReadingsTable.from_arrays(
        t, np.repeat(poses.position, reps, axis=0), values, node=np.repeat(np.array(ids), reps)
    )
    write_readings(out / "readings.csv", table)
    print(f"wrote {out / 'nodes.csv'} and {out / 'readings.csv'}")


if __name__ == "__main__":
    main()
