"""The output folder of ``mcstudy run``: ``summary.json`` (the ``run --json`` document)
and the Monte Carlo tables as CSV, written atomically (no plotting library loaded)."""

import json

from mcstudy.io.atomic import atomic_directory
from mcstudy.studies.tables import flight_seeds_frame, montecarlo_tables

__all__ = ["write_montecarlo"]


def write_montecarlo(result, out_dir, flight=None):
    """Write a Monte Carlo result atomically into ``out_dir``: ``summary.json`` and the
    tables of :func:`mcstudy.studies.tables.montecarlo_tables` as CSV; with end-to-end
    ``flight`` figures also ``flight_seeds.csv`` (each seed's error, per estimator)."""
    from mcstudy.studies.montecarlo import summary_dict

    tables = montecarlo_tables(result)
    if flight is not None:
        tables["flight_seeds"] = flight_seeds_frame(flight)
    with atomic_directory(out_dir) as tmp:
        (tmp / "summary.json").write_text(json.dumps(summary_dict(result, flight), indent=1)
                                          + "\n")
        for name, df in tables.items():
            df.to_csv(tmp / f"{name}.csv", index=False)
