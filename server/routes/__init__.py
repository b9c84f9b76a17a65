"""One router per resource: pose, status, control, recordings, calibrations, websockets, pages."""
