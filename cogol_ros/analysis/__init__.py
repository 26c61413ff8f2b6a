"""Statistics of comparisons over seeds: paired differences, IQM, Holm over a protocol's claims."""
