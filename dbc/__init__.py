"""The project's bus contract as package data: `torquecomp_p2.dbc` and the shipped `torquecomp.toml`."""
