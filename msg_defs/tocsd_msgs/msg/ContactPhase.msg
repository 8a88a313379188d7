# One phase of a contact schedule: the end effectors in contact and how long it lasts.
string[] end_effectors
# Phase duration [s].
float64 duration
