"""Real-time loop, motor-driver link, watchdog and the simulated torque-controlled arm."""
