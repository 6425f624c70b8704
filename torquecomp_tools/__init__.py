"""torquecomp's engineering tools: the benches (`torquecomp bench`) and the figures (`torquecomp plot`).

Not part of the gateway: the firmware never imports this package. Its commands reach the
`torquecomp` command line through the `torquecomp.commands` entry-point group
(pyproject.toml), and only where this package and what it needs are installed.
"""
