"""Readers and writers: SemanticKITTI layout (here), LAS/LAZ, PLY/PCD and ROS bags (importers)."""
