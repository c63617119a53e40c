"""The statistics: designs, response surfaces and their ANOVA, optimizers."""
