"""soacosim fmu."""
