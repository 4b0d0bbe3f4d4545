"""Column names of a trajectory's arrays (no jax: the plots and NumPy readers use them).

`state` (n, 8) is in `State` order, `reference` (n, 5) in `RefRecord` order; read a column by
name, e.g. `traj["state"][:, ST["alpha"]]`.
"""

STATE_COLUMNS = ("X", "Y", "theta", "s", "alpha", "omega", "v", "alpha_dot")
REFERENCE_COLUMNS = ("X", "Y", "theta", "s", "alpha")
ST = {name: i for i, name in enumerate(STATE_COLUMNS)}
REF = {name: i for i, name in enumerate(REFERENCE_COLUMNS)}
