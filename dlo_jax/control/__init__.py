"""Control: colored noise, the TCP tracking law, MPPI, plants and closed-loop trials."""
