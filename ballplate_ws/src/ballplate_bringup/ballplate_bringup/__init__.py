"""Composition of the other packages: graph descriptions, the headless experiment runner, the emulated plant."""
