"""Sub-commands of the `lzbench` CLI, one module each (see lzbench.cli)."""
