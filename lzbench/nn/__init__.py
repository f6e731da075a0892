"""Shared neural-network parts: blocks, losses, schedules, augmentation and the trainer.

Heavy imports (torch) happen when a submodule is imported: `from lzbench.nn.trainer import Trainer`.
"""
