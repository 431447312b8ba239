"""VehicleAdapter implementations (MAVLink, CAN, detached CCL)."""
