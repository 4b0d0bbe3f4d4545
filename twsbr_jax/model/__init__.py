"""The robot: parameters, equations of motion, integrators."""
