"""Test helpers shared by the suite (oracles, problem builders, paths); not tests themselves."""
