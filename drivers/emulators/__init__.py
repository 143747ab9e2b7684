"""Protocol peers that stand in for real devices: an HSES controller, a DH Modbus-RTU gripper and a
DH legacy-CAN gripper. They speak the real wire formats over real sockets / python-can buses, so
the drivers are tested end to end; they are also usable for bench demos without hardware."""
