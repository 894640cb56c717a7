// GameObject > vrgps > Annotation Rig: the rig, its markers and its panel in one object,
// wired to the scene's main camera (which gets a HeadPoseDriver if it has none).
using UnityEditor;
using UnityEngine;
using Vrgps.Unity;

namespace Vrgps.Editor
{
    public static class VrgpsMenu
    {
        [MenuItem("GameObject/vrgps/Annotation Rig", false, 10)]
        static void CreateRig()
        {
            var go = new GameObject("vrgps Annotation Rig");
            var rig = go.AddComponent<VrgpsRig>();
            if (Camera.main != null)
            {
                rig.head = Camera.main.transform;
                rig.trackingSpace = Camera.main.transform.parent;
                if (Camera.main.GetComponent<HeadPoseDriver>() == null)
                    Undo.AddComponent<HeadPoseDriver>(Camera.main.gameObject);
            }
            rig.cue = go.AddComponent<AudioSource>();
            var markers = go.AddComponent<Markers>();
            markers.rig = rig;
            var panelObject = new GameObject("vrgps Status Panel");
            panelObject.transform.SetParent(go.transform, false);
            var panel = panelObject.AddComponent<StatusPanel>();
            panel.rig = rig;
            Undo.RegisterCreatedObjectUndo(go, "Create vrgps Annotation Rig");
            Selection.activeGameObject = go;
        }
    }
}
