"""The simulator: batched world model, scenario files, device emulators, time modes."""
