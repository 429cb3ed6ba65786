"""soacosim cosim."""
