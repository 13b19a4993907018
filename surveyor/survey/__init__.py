"""Pure survey logic: grid plans, walk order, capture sessions, quality checks, coverage, evaluation."""
