"""Research checks of trained models, behind the measurements of docs/results.md: what the decoder imagines
(`decoder_check`), what relabelled tuples imagine against the test process (`relabel_check`, `lost_sales_relabel`),
how far apart the beliefs of two z are (`belief_separation`)."""
