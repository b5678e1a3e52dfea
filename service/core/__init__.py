"""Settings and domain errors shared by the service's layers."""
