"""Recording runs to MCAP, replaying them, and analysing them offline."""
