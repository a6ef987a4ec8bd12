"""What every ballplate package shares: plant parameters, the actuation chain, the topic contract."""
