"""The paper's experiments: specs, trials, the runner, reports and plots."""
