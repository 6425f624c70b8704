"""torquecomp's fleet replay: many vehicles' logs on Dask distributed, each engine's Ĉ over its life.

An optional extra (`pip install torquecomp[fleet]`: dask[distributed], pyarrow, matplotlib), outside
the gateway's imports; `torquecomp fleet` is its plug-in subcommand (`cli`). docs/fleet.md is the
user's guide.

- `sources`: what to replay: a folder tree or a manifest, as vehicles with their drives in time order;
- `drive`: one drive replayed from the state the previous one left (what a worker runs; no Dask);
- `tables`: the output tables' schemas and their atomic Parquet files;
- `runner`: the vehicles' chains of drives on a Dask cluster (or in-process), resumable;
- `report`: drift rates, the summary table and the figures;
- `cli`: `torquecomp fleet run` and `torquecomp fleet report`.
"""
