; Furniture assembly by a one-handed robot, in STRIPS with typing (what pyperplan 2.1 reads).
; Parts are picked up one at a time and connected by insert or screw; connecting releases
; the part. A part may be connected only onto a grounded target: a fixed jig on the work
; table, or a part already connected to something grounded (so the column goes in before
; the seat). STRIPS has no negation, so "free" is the positive fact on-table.
(define (domain assembly)
  (:requirements :strips :typing)
  (:types part)
  (:predicates
    (hand-empty)
    (holding ?p - part)
    (on-table ?p - part)              ; free: loose on the table, not held, not connected
    (grounded ?p - part)              ; fixed, or connected to something grounded
    (connected ?p - part ?t - part)
    (can-insert ?p - part ?t - part)  ; static: the furniture's connection graph
    (can-screw ?p - part ?t - part))  ; static: the furniture's connection graph

  (:action pick-up
    :parameters (?p - part)
    :precondition (and (hand-empty) (on-table ?p))
    :effect (and (holding ?p) (not (hand-empty)) (not (on-table ?p))))

  (:action insert
    :parameters (?p - part ?t - part)
    :precondition (and (holding ?p) (can-insert ?p ?t) (grounded ?t))
    :effect (and (connected ?p ?t) (grounded ?p) (hand-empty) (not (holding ?p))))

  (:action screw
    :parameters (?p - part ?t - part)
    :precondition (and (holding ?p) (can-screw ?p ?t) (grounded ?t))
    :effect (and (connected ?p ?t) (grounded ?p) (hand-empty) (not (holding ?p)))))
