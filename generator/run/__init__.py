"""Running a recipe: the retrying worker, the process pool, the Ray backend and `opacify add`."""
