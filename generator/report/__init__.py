"""Looking at a finished dataset: depth metrics, `opacify eval`, contact sheets, the HTML report."""
