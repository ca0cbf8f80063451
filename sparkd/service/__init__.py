"""sparkd as a service on the robot PC: the service manager's notifications and watchdog, the
journal's log records, the Prometheus endpoint and the reload on SIGHUP (docs/service.md)."""
