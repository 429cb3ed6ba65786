"""soacosim controllers."""
