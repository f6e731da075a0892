"""Datasets: synthetic presets and real-data adapters; importing registers them (lzbench.datasets.*)."""

from lzbench.datasets import real, synthetic  # noqa: F401
