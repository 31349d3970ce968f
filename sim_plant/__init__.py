"""Physics behind the same wire: arm dynamics and simulated motor drivers."""
