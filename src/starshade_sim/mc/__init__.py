"""Fed a campaign: Monte Carlo runs on Dask (calling `starshade_sim.run` directly) and their report."""
