"""Transport: MAVLink dialect and link, Zenoh mocap, flight log."""
