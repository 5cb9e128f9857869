// Weather recipes.
