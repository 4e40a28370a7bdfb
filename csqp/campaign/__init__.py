"""Randomized safety campaigns: scenes drawn from a spec, closed loops fanned out on Ray, a results
store that resumes, and an aggregate report (`csqp campaign generate | run | report`)."""
