"""Persistence: the ORM models, the engine factory and the :class:`~service.db.store.Store`."""
