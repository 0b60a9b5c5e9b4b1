"""Short scenarios that several test files run (imported by them, not collected)."""

# a short reference scenario: Fig. 5's law, a step of 0.5 rad at 0.5 s, 2 s in all (the error
# window starts at 1.5 s), so that a chain run costs a fraction of a second
STEP_TOML = """
name = "quick_step"
kind = "reference"
model = "CP"
[reference]
kind = "step"
amplitude = 0.5
t_step = 0.5
[controller]
Q = [100.0, 1.0]
R = 1.0
[initial]
kind = "equilibrium"
branch = -1
[simulation]
t_final = 2.0
"""
