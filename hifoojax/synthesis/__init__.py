"""Controller synthesis: the HIFOO driver and the full-order H-infinity bound."""
