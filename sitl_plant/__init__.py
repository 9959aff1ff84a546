"""A simulated PX4 quadcopter on the MAVLink wire, with wind."""
