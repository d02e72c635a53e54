"""Adapters to other frameworks' interfaces (Brax's `envs.Env`)."""
