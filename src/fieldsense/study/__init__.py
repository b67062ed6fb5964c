"""Monte-Carlo studies of the paper's Fig. 8: shared cells, tasks, workers, results, figures."""
