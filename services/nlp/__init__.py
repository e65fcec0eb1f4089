"""The nlp service: instruction text -> phrases -> goal / constraint / uninformative -> a grounded Task."""
