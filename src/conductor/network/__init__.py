"""Network and Age-of-Information model: uplink, downlink and the AoI composer."""
