"""Fed a bag: reading (and recovery), writing, metrics, the analysis report, plots and the offline
GNC re-run. Needs neither rclpy nor Dask."""
