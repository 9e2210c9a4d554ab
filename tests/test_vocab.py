from torchvision.models.detection import FasterRCNN_ResNet50_FPN_V2_Weights, KeypointRCNN_ResNet50_FPN_Weights

from handover_cli import vocab


def test_embedded_vocabularies_match_torchvision_weight_metadata():
    assert vocab.COCO_CATEGORIES == FasterRCNN_ResNet50_FPN_V2_Weights.COCO_V1.meta["categories"]
    assert vocab.COCO_KEYPOINT_NAMES == KeypointRCNN_ResNet50_FPN_Weights.COCO_V1.meta["keypoint_names"]


def test_the_placeholders_leave_cocos_80_classes():
    assert len([name for name in vocab.COCO_CATEGORIES if name not in vocab.PLACEHOLDERS]) == 80
