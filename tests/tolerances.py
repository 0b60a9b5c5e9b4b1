"""Tolerances used across the test suite, in one place."""

MODEL_REL = 1e-12  # CP default route against mpmath (relative)
MODEL_ABS = 1e-14  # ... absolute where values vanish
FD_REL = 1e-6  # finite-difference checks of gradients / Coriolis identities
ENERGY_REL = 1e-8  # energy conservation, zero damping
REG_REFINE_TIP = 1e-3  # m, tip change when the mass regularisation is refined 10x
