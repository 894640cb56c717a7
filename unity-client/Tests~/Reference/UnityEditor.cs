// Reference declarations of the UnityEditor members Vrgps.Editor uses, from Unity's C#
// reference source for 6000.0 (UnityCsReference, branch 6000.0): Editor/Mono/MenuItem.cs,
// Editor/Mono/Undo/Undo.bindings.cs, Editor/Mono/Selection/Selection.bindings.cs. CI only.
using System;
using UnityEngine;

namespace UnityEditor
{
    [AttributeUsage(AttributeTargets.Method, AllowMultiple = true)]
    public sealed class MenuItem : Attribute
    {
        public MenuItem(string itemName) { }
        public MenuItem(string itemName, bool isValidateFunction) { }
        public MenuItem(string itemName, bool isValidateFunction, int priority) { }
    }

    public partial class Undo
    {
        public static void RegisterCreatedObjectUndo(UnityEngine.Object objectToUndo, string name) { }
        public static T AddComponent<T>(GameObject gameObject) where T : Component { throw null; }
    }

    public sealed partial class Selection
    {
        public static GameObject activeGameObject { get { throw null; } set { } }
    }
}
