"""The closed loop: the setup object, the reference table, the scan, `simulate`."""
