"""A simulated EtherCAT segment: SII images from ESI files (sii), the slave controllers and
the segment that answers frames (esc), and the raw-socket server process (wire)."""
