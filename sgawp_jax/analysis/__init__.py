"""Tables, plots and videos of finished runs and sweeps."""
