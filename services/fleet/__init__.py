"""The cloud's view of the fleet over Zenoh: which buses are up, what each last reported and
how far each model version has driven (``monitor.FleetMonitor``). Ingest's bridge runs one;
the gate reads its tallies for the rollout watch and the dashboard."""
