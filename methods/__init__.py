"""The landing-zone methods; importing this package registers each of them (lzbench.methods.*)."""

# One module per method; a network shared by two registrations (CENet) lives in one module.
from lzbench.methods import cenet, convpoint, fidnet, scherer  # noqa: F401
