"""Networks and routes by name: the shipped catalogue (``networks``, ``routes``,
``data/routes.json``), a user's world (``user_world``, ``add``), route references by name
(``references``) and the survey that freezes the shipped routes (``survey``)."""
