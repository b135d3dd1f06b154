"""Running a job: inputs -> frames -> written outputs, for one input or a batch (no click)."""
