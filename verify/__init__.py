"""The verifier: predicate abstraction (z3), product exploration, reports."""
