"""roadvib's command line and stage wiring: the only package that knows sim, features
and models."""
