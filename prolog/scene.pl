/*  scene.pl — the scenekb knowledge base schema (module scene).
    Placeholder: the full schema lands with issue 2.
*/
:- module(scene, []).
