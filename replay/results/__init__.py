"""The results of a replay, written in one place: the rows of each estimator's reports (`rows`), the table's
declared schema (`schema`), the table held in memory, its digest, comparison and text (`table`), and the
table streamed to Parquet or CSV as the rows come (`sink`, with its file writer, digest and running
comparison in `parts`)."""
