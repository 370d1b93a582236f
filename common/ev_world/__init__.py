"""The EV world model (§IV): its config (config), the battery and charging physics of eqs. (4)-(8) (battery),
the drivers and their stations (drivers), the scenarios and day choice (scenarios), the observation and
action spaces (spaces), an EV's deadline read from its observation (deadline), and the prices: files
(price_files), local days (daily_prices), the weekday split (day_split), normalisation and station prices
(price_scale), loading (prices), the synthetic year (price_synth) and the scripts that calibrate it and trim
the shipped file (calibrate_prices, trim_prices; data/isone)."""
