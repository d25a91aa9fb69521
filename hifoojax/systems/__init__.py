"""Plant and controller data, and the closed loop that joins them."""
