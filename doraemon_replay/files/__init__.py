"""Files a user gives and gets: inputs opened with one clear error, outputs staged and
published without overwriting anything already recorded."""
