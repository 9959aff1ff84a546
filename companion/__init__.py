"""PX4 offboard companion: MPC position control in wind over MAVSDK."""
