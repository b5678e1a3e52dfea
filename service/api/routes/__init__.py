"""One router per resource; each route validates, calls the engine and serialises."""
